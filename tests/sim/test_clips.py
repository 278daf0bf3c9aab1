import json
import re

import numpy as np
import pytest

from membank.bank import Bank
from pipeline.sim import clips as sim_clips
from pipeline.sim.clips import CAMERAS, plan_clips, read_truth, render_clip, synth_hoi4d

from .conftest import membank

CLIP_RE = re.compile(r"^ZY2021080000[1-4]/H\d/C\d{1,2}/N\d{2}/S\d{1,3}/s\d{2}/T\d$")


def test_plan_is_seeded_unique_and_in_the_hoi4d_scheme():
    a, b = plan_clips(20, 4), plan_clips(20, 4)
    assert a == b and a != plan_clips(20, 5)
    assert len({s.clip for s in a}) == 20
    assert all(CLIP_RE.match(s.clip) for s in a)
    # Camera and human pair as in the release; every seen category shows up.
    assert all(s.clip.split("/")[1] == f"H{CAMERAS.index(s.clip.split('/')[0]) + 1}" for s in a)
    assert {s.category for s in a[:8]} == {"mug", "bottle", "bowl", "bucket", "kettle", "knife", "stapler", "hammer"}
    assert all(s.side == "right" or s.category == "bucket" for s in a)
    with pytest.raises(ValueError, match="unknown synthetic category"):
        plan_clips(2, 0, ["teapot"])


def test_a_clip_does_what_its_events_say():
    spec = next(s for s in plan_clips(8, 11, size=(320, 180), frames=20) if s.category == "mug")
    clip = render_clip(spec)
    again = render_clip(spec)
    np.testing.assert_array_equal(clip.frames, again.frames)  # deterministic for a seed
    ev = {e.name: e for e in clip.events}
    assert [e.name for e in clip.events] == ["Reachout", "Grasp", "Pickup", "putdown", "rest"]
    assert clip.events[0].start == 0 and clip.events[-1].end == spec.frames
    assert all(a.end == b.start for a, b in zip(clip.events, clip.events[1:], strict=False))
    z = clip.object_poses[:, :3, 3]
    rest = z[0]
    # Still until the pickup, lifted during it, back where it was after putdown.
    np.testing.assert_allclose(z[: ev["Pickup"].start], np.broadcast_to(rest, (ev["Pickup"].start, 3)), atol=1e-9)
    assert np.linalg.norm(z[ev["Pickup"].end - 1] - rest) > 0.05
    np.testing.assert_allclose(z[ev["putdown"].end - 1], rest, atol=1e-6)
    # The hand touches the grasped part from the first Grasp frame on, and its mask meets the object's.
    t = clip.truth["contact_frame"]
    assert t == ev["Grasp"].start and len(clip.truth["contact_points_3d"]) > 0
    hand = clip.masks[t] == clip.truth["hand_palette_index"]
    obj = np.isin(clip.masks[t], list(clip.truth["palette"].values()))
    grown = np.zeros_like(hand)
    grown[1:-1, 1:-1] = hand[1:-1, 1:-1] | hand[:-2, 1:-1] | hand[2:, 1:-1] | hand[1:-1, :-2] | hand[1:-1, 2:]
    assert (grown & obj).any()
    # No hand over the object in the first frame: an unoccluded source frame exists.
    assert not (clip.masks[0] == clip.truth["hand_palette_index"]).any()
    # kps2D are the joints projected; the pickles hold the keys HOI4D has, with its shapes.
    hand_t = clip.hands[spec.side][t]
    np.testing.assert_allclose(hand_t["kps2D"], clip.intrinsics.project(clip.keypoints_3d[t]), atol=1e-3)
    assert hand_t["poseCoeff"].shape == (48,) and hand_t["beta"].shape == (10,) and hand_t["trans"].shape == (3,)
    assert 0.15 < float(hand_t["trans"][2]) < 1.0
    # objpose: the object box centre in the camera frame.
    entry = clip.objposes[0][0]
    assert set(entry) >= {"id", "label", "center", "rotation", "dimensions"} and entry["label"] == "Watercup"


def test_synth_then_ingest_mines_contacts_on_the_grasped_part(synth_set, tmp_path):
    root, report = synth_set
    assert len(report.written) == 4 and not report.failed
    listed = (root / "release.txt").read_bytes().decode().split("\r\n")
    assert listed[:-1] == report.written
    bank_dir = tmp_path / "bank"
    out = membank("ingest", "hoi4d", str(root), "--out", str(bank_dir), "--workers", "1", "--no-progress")
    assert out.returncode == 0, out.stderr
    rows = Bank.open(bank_dir).connect().execute(
        "select clip, crop_box, contact_points, image_width, image_height, contact_frame from triplets"
    ).fetchall()
    assert {r[0] for r in rows} == set(report.written)  # at least one triplet per clip
    errors, on_part = [], []
    for clip, box, pts, w, h, contact_frame in rows:
        truth = read_truth(root, clip)
        assert contact_frame == truth["contact_frame"]
        x0, y0, x1, y1 = box
        pts = np.asarray(pts)
        full = np.stack([x0 + (pts[:, 0] + 0.5) * (x1 - x0) / w - 0.5, y0 + (pts[:, 1] + 0.5) * (y1 - y0) / h - 0.5], 1)
        gt = np.asarray(truth["contact_points_2d"])
        errors += np.linalg.norm(full[:, None] - gt[None], axis=-1).min(axis=1).tolist()
        labels = truth["part_labels"]
        want = truth["parts"][truth["grasped_part"]]
        for u, v in np.rint(full).astype(int):
            window = labels[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2]
            on_part.append(bool((window == want).any()))
    assert np.median(errors) < 10.0
    assert all(on_part)  # the grasped part's own mask, though HOI4D's palette gives most parts one index


def test_resume_and_failures_are_recorded(tmp_path, monkeypatch):
    real = sim_clips.render_clip

    def flaky(spec):
        if spec.index == 1:
            raise RuntimeError("boom")
        return real(spec)

    monkeypatch.setattr(sim_clips, "render_clip", flaky)
    first = synth_hoi4d(tmp_path, 3, seed=1, size=(160, 96), frames=12)
    assert len(first.written) == 2 and len(first.failed) == 1
    failure = json.loads((tmp_path / "_truth/failures.jsonl").read_text().splitlines()[0])
    assert failure["error"] == "RuntimeError: boom" and failure["clip"] == first.failed[0]
    assert first.failed[0] not in (tmp_path / "release.txt").read_text()
    monkeypatch.setattr(sim_clips, "render_clip", real)
    second = synth_hoi4d(tmp_path, 3, seed=1, size=(160, 96), frames=12)
    assert second.skipped == first.written and second.written == first.failed
    assert len((tmp_path / "release.txt").read_text().splitlines()) == 3


def test_cli_verb(tmp_path):
    out = membank("synth", "hoi4d", str(tmp_path / "d"), "--clips", "1", "--size", "160x96", "--frames", "12")
    assert out.returncode == 0, out.stderr
    assert "1 clips written" in out.stdout
    assert (tmp_path / "d/release.txt").exists()
    bad = membank("synth", "hoi4d", str(tmp_path / "e"), "--size", "big")
    assert bad.returncode == 2 and "640x360" in bad.stderr
    bad = membank("synth", "hoi4d", str(tmp_path / "e"), "--category", "teapot")
    assert bad.returncode == 2 and "teapot" in bad.stderr


def test_workers_give_the_same_clips(tmp_path):
    one = synth_hoi4d(tmp_path / "a", 3, seed=2, size=(160, 96), frames=12)
    two = synth_hoi4d(tmp_path / "b", 3, seed=2, size=(160, 96), frames=12, workers=2)
    assert one.written == two.written and len(one.written) == 3
    for clip in one.written:
        a, b = read_truth(tmp_path / "a", clip), read_truth(tmp_path / "b", clip)
        assert a["contact_points_2d"] == b["contact_points_2d"]
        np.testing.assert_array_equal(a["part_labels"], b["part_labels"])
