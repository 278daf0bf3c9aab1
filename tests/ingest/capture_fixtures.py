"""Capture folders rendered by the synthetic world: the object alone and the hand grasping it, one still camera.

A synthetic clip (``pipeline.sim.clips``) is a fixed camera watching a hand reach for a resting object and
grasp it; the object does not move before the pickup. Its contact frame is the capture's grasp frame and
its latest earlier frame with no hand in view (the object where it is) is the object-alone frame, so a capture and the
clip's HOI4D-layout route see the same scene. The clip's truth sidecar (grasped part, true contacts, part
labels of the object at rest) scores what the capture ingest mines.

Also a script, for the figure in docs/captures.md (render, then ingest with the real verb, then score)::

    .venv/bin/python tests/ingest/capture_fixtures.py render WORK --captures 24 --size 640x480 --seed 0
    .venv/bin/membank ingest captures WORK/captures --out WORK/bank --hands keypoints-file
    .venv/bin/python tests/ingest/capture_fixtures.py score WORK
    .venv/bin/python tests/ingest/capture_fixtures.py sheet WORK --name NAME --out docs/capture_example.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from membank.camera import depth_to_millimetres
from membank.ingest import captures
from membank.ingest.contact import frame_points
from pipeline.sim.clips import RenderedClip, plan_clips, render_clip


def render_clips(n: int, seed: int, size: tuple[int, int] = (320, 240), frames: int = 24) -> list[RenderedClip]:
    """``n`` rendered synthetic clips of the set ``seed`` (categories in turn) that have an object-alone frame
    (:func:`object_alone_frame`; at 24 frames the first one usually is), the first such of up to 3n."""
    found: list[RenderedClip] = []
    for spec in plan_clips(3 * n, seed, size=size, frames=frames):  # a set's clip i is the same for any size
        clip = render_clip(spec)
        if object_alone_frame(clip, clip.truth["contact_frame"]) is not None:
            found.append(clip)
        if len(found) == n:
            return found
    raise RuntimeError(f"set {seed}: fewer than {n} of {3 * n} clips show the object without the hand")


def object_alone_frame(clip: RenderedClip, before: int) -> int | None:
    """The latest frame before ``before`` with no hand pixel and the object where it is at ``before``; None
    when the hand is in view all along (the reach starts inside the picture)."""
    hand_index = clip.truth["hand_palette_index"]
    for t in range(before - 1, -1, -1):
        if np.allclose(clip.object_poses[t], clip.object_poses[before]) and not (clip.masks[t] == hand_index).any():
            return t
    return None


def write_capture(folder: Path, clip: RenderedClip, keypoints: str | None = "2d", mask: bool = False,
                  grasp_frame: int | None = None, object_frame: int | None = None) -> Path:
    """Write ``clip`` as a capture folder; returns it.

    ``keypoints``: '2d' (the clip's ``kps2D``, what the HOI4D route reads), '3d' (the renderer's exact
    joints) or None (no keypoints.json). ``mask``: write object_mask.png from the truth's part labels.
    ``grasp_frame`` default: the truth's contact frame; ``object_frame`` default: :func:`object_alone_frame`.
    """
    truth = clip.truth
    side = truth["hand_side"]
    t_g = truth["contact_frame"] if grasp_frame is None else grasp_frame
    t_o = object_alone_frame(clip, t_g) if object_frame is None else object_frame
    if t_o is None:
        raise ValueError(f"{clip.spec.clip}: no frame before {t_g} shows the object without the hand")
    folder.mkdir(parents=True, exist_ok=True)
    for name, t in ((captures.OBJECT_COLOR, t_o), (captures.GRASP_COLOR, t_g)):
        cv2.imwrite(str(folder / name), cv2.cvtColor(clip.frames[t], cv2.COLOR_RGB2BGR))
    for name, t in ((captures.OBJECT_DEPTH[0], t_o), (captures.GRASP_DEPTH[0], t_g)):
        cv2.imwrite(str(folder / name), depth_to_millimetres(clip.depth[t]))
    K = clip.intrinsics
    (folder / captures.INTRINSICS[0]).write_text(json.dumps(
        {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height}))
    (folder / captures.META).write_text(json.dumps(
        {"category": truth["category"], "part": truth["grasped_part"], "hand_side": side}))
    if keypoints == "2d":
        record = {"side": side, "keypoints_2d": clip.hands[side][t_g]["kps2D"].tolist()}
    elif keypoints == "3d":
        record = {"side": side, "keypoints_3d": clip.keypoints_3d[t_g].tolist()}
    else:
        record = None
    if record is not None:
        (folder / captures.KEYPOINTS).write_text(json.dumps(record))
    if mask:
        cv2.imwrite(str(folder / captures.OBJECT_MASK), (clip.part_labels > 0).astype(np.uint8) * 255)
    return folder


def untouched_frame(clip: RenderedClip, clearance: float = 0.05) -> int:
    """The first frame whose hand is posed in view with every true joint more than ``clearance`` metres from
    the object at rest (a capture of a hand that does not touch the object)."""
    side = clip.truth["hand_side"]
    t_o = object_alone_frame(clip, clip.truth["contact_frame"])
    vs, us = np.nonzero(clip.part_labels > 0)
    surface = clip.intrinsics.deproject(np.stack([us, vs], axis=1), clip.depth[t_o][vs, us])
    for t in sorted(clip.hands[side]):
        joints = clip.keypoints_3d[t]
        if np.linalg.norm(surface[:, None] - joints[None], axis=-1).min() > clearance:
            return t
    raise ValueError(f"{clip.spec.clip}: the hand is never in view clear of the object")


TRUTH_DIR = "_truth"  # WORK/_truth/<capture>.json + .npz beside WORK/captures/, outside every capture


def render_set(work: Path, n: int, seed: int, size: tuple[int, int]) -> None:
    """``n`` captures under ``work/captures/`` (2-D keypoints files, no masks) and their truth sidecars."""
    for i, clip in enumerate(render_clips(n, seed, size)):
        name = f"{i:03d}-{clip.truth['category']}-{clip.truth['grasped_part']}"
        write_capture(work / "captures" / name, clip)
        (work / TRUTH_DIR).mkdir(parents=True, exist_ok=True)
        keep = ("category", "grasped_part", "parts", "contact_points_2d")
        (work / TRUTH_DIR / f"{name}.json").write_text(json.dumps({k: clip.truth[k] for k in keep}))
        np.savez_compressed(work / TRUTH_DIR / f"{name}.npz", part_labels=clip.part_labels)


def score_set(work: Path) -> None:
    """Print, over the bank's capture triplets, the share of contact points on the grasped part and the median
    distance (full-frame px) from each to the nearest true contact."""
    from membank.bank import Bank

    names = sorted(p.stem for p in (work / TRUTH_DIR).glob("*.json"))
    table = Bank.open(work / "bank").read_triplets(["clip", "crop_box", "image_width", "contact_points"])
    rows = {r["clip"]: r for r in table.to_pylist()}
    on, errors = [], []
    for name in names:
        if name not in rows:
            print(f"{name}: no triplet")
            continue
        truth = json.loads((work / TRUTH_DIR / f"{name}.json").read_text())
        labels = np.load(work / TRUTH_DIR / f"{name}.npz")["part_labels"]
        points = frame_points(rows[name])
        on += _on_part(points, labels, truth["parts"][truth["grasped_part"]]).tolist()
        true = np.asarray(truth["contact_points_2d"], float)
        errors += np.linalg.norm(points[:, None] - true[None], axis=-1).min(axis=1).tolist()
    print(f"{len(rows)} triplets from {len(names)} captures; contact points on the grasped part {sum(on)}/{len(on)} "
          f"({sum(on) / max(len(on), 1):.1%}); median error {np.median(errors):.1f} px, p90 "
          f"{np.percentile(errors, 90):.1f} px")


def sheet(work: Path, name: str, out: Path, height: int = 240) -> None:
    """A picture of one capture end to end: object.png, grasp.png with the 2-D skeleton, the stored crop with
    the mined contact points (white)."""
    from membank import hand, schema
    from membank.bank import Bank

    folder = work / "captures" / name
    row = next(r for r in Bank.open(work / "bank").read_triplets().to_pylist() if r["clip"] == name)
    grasp = cv2.imread(str(folder / captures.GRASP_COLOR))
    kps = np.reshape(row["keypoints_2d"], (21, 2))
    for a, b in hand.BONES:
        cv2.line(grasp, tuple(int(round(x)) for x in kps[a]), tuple(int(round(x)) for x in kps[b]), (0, 200, 0), 2)
    crop = cv2.cvtColor(schema.decode_image(row["image"]), cv2.COLOR_RGB2BGR)
    for u, v in np.reshape(row["contact_points"], (-1, 2)):
        cv2.circle(crop, (int(round(u)), int(round(v))), 5, (255, 255, 255), -1)
        cv2.circle(crop, (int(round(u)), int(round(v))), 5, (0, 0, 0), 1)
    panels = [cv2.imread(str(folder / captures.OBJECT_COLOR)), grasp, crop]
    panels = [cv2.resize(p, (round(p.shape[1] * height / p.shape[0]), height), interpolation=cv2.INTER_AREA)
              for p in panels]
    cv2.imwrite(str(out), np.hstack(panels))


def on_grasped_part(points: np.ndarray, clip: RenderedClip) -> np.ndarray:
    """``(k,)`` bool: each full-frame point ``(k, 2)`` within 1 px of the grasped part in the clip's part labels
    (the object at rest, no hand)."""
    return _on_part(points, clip.part_labels, clip.truth["parts"][clip.truth["grasped_part"]])


def _on_part(points: np.ndarray, labels: np.ndarray, want: int) -> np.ndarray:
    out = []
    for u, v in np.rint(points).astype(int):
        out.append(bool((labels[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2] == want).any()))
    return np.array(out, bool)


def main() -> None:
    ap = argparse.ArgumentParser(description="Rendered captures for `membank ingest captures`, and their score.")
    ap.add_argument("action", choices=("render", "score", "sheet"))
    ap.add_argument("work", type=Path)
    ap.add_argument("--name", help="sheet: the capture to draw")
    ap.add_argument("--out", type=Path, default=Path("docs/capture_example.png"), help="sheet: the picture")
    ap.add_argument("--captures", type=int, default=24)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.action == "render":
        width, height = (int(v) for v in args.size.split("x"))
        render_set(args.work, args.captures, args.seed, (width, height))
    elif args.action == "score":
        score_set(args.work)
    else:
        sheet(args.work, args.name, args.out)


if __name__ == "__main__":
    main()
