"""`membank ingest captures` on captures rendered by the synthetic world (capture_fixtures.py)."""

import json

import cv2
import numpy as np
import pytest
from capture_fixtures import on_grasped_part, render_clips, untouched_frame, write_capture
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from membank import hand, hand_backends, viz
from membank.bank import Bank
from membank.cli import _register_plugins, app
from membank.ingest import captures, engines, jobs
from membank.ingest.contact import MiningOptions, frame_points, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots
from pipeline.sim.clips import write_synthetic_clip

OPTIONS = captures.CaptureOptions("test", hands=captures.KEYPOINTS_FILE_BACKEND)


@pytest.fixture(scope="module")
def clips():
    return render_clips(3, seed=2, size=(320, 240))


def _mine(folder, options=OPTIONS):
    result = captures.process_capture(captures.CaptureSpec(folder.name, str(folder)), options)
    assert result.failure is None, result.failure
    return result.table.to_pylist()[0]


@pytest.mark.parametrize("mask", [False, True], ids=["segmented", "object_mask.png"])
def test_contact_points_on_the_grasped_part(clips, tmp_path, mask):
    for i, clip in enumerate(clips):
        row = _mine(write_capture(tmp_path / f"c{i}", clip, mask=mask))
        points = frame_points(row)
        assert len(points) == 5
        assert on_grasped_part(points, clip).all(), (clip.truth["category"], clip.truth["grasped_part"])
        truth = np.asarray(clip.truth["contact_points_2d"])
        error = np.linalg.norm(points[:, None] - truth[None], axis=-1).min(axis=1)
        assert np.median(error) < 6.0
        assert (row["source"], row["clip"], row["hand_side"]) == ("capture", f"c{i}", clip.truth["hand_side"])
        assert (row["category"], row["part"], row["event"]) == (clip.truth["category"], clip.truth["grasped_part"],
                                                                "Grasp")
        assert (row["contact_frame"], row["source_frame"], row["keypoints_3d_source"]) == (1, 0, "depth")
        kps2d = clip.hands[clip.truth["hand_side"]][clip.truth["contact_frame"]]["kps2D"]
        assert row["keypoints_2d"] == pytest.approx(kps2d.ravel())


def test_gesture_equals_the_hoi4d_route_within_lifting_error(clips, tmp_path):
    root = tmp_path / "hoi4d"
    for clip in clips:
        write_synthetic_clip(root, clip)
    for i, clip in enumerate(clips):
        (hoi4d,) = mine_clip(Hoi4dClip(Hoi4dRoots.discover(root), clip.spec.clip), MiningOptions()).rows
        row = _mine(write_capture(tmp_path / f"c{i}", clip, grasp_frame=hoi4d["contact_frame"]))
        side = clip.truth["hand_side"]
        true_gesture = hand.canonicalize(clip.keypoints_3d[hoi4d["contact_frame"]], side)
        between = np.linalg.norm(np.reshape(row["gesture"], (21, 3)) - hoi4d["gesture"], axis=1)
        lifting = np.linalg.norm(hoi4d["gesture"] - true_gesture, axis=1)
        # the two routes lift the same 2-D joints over the same depth; only their hand masks differ
        assert between.mean() < lifting.mean(), clip.truth["category"]
        assert between.mean() < 0.05


def test_given_3d_joints_are_kept(clips, tmp_path):
    clip = clips[0]
    row = _mine(write_capture(tmp_path / "c", clip, keypoints="3d"))
    t = clip.truth["contact_frame"]
    assert row["keypoints_3d_source"] == "file"
    assert np.reshape(row["keypoints_3d"], (21, 3)) == pytest.approx(clip.keypoints_3d[t], abs=1e-6)
    assert on_grasped_part(frame_points(row), clip).all()


def _bad_captures(root, clip) -> dict[str, tuple[str, str]]:
    """Write one capture per bad input under ``root``; name → (failure stage, words its error must hold)."""
    write_capture(root / "no_keypoints", clip, keypoints=None)
    write_capture(root / "not_touching", clip, grasp_frame=untouched_frame(clip))
    f = write_capture(root / "no_hand_in_depth", clip)
    (f / captures.GRASP_DEPTH[0]).write_bytes((f / captures.OBJECT_DEPTH[0]).read_bytes())
    (write_capture(root / "depth_missing", clip) / captures.GRASP_DEPTH[0]).unlink()
    f = write_capture(root / "depth_8bit", clip)
    depth = cv2.imread(str(f / captures.OBJECT_DEPTH[0]), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(f / captures.OBJECT_DEPTH[0]), (depth // 16).astype(np.uint8))
    f = write_capture(root / "sizes", clip)
    rgb = cv2.imread(str(f / captures.GRASP_COLOR))
    cv2.imwrite(str(f / captures.GRASP_COLOR), cv2.resize(rgb, (rgb.shape[1] // 2, rgb.shape[0] // 2)))
    f = write_capture(root / "wrong_side", clip)
    meta = json.loads((f / captures.META).read_text())
    other = "left" if meta["hand_side"] == "right" else "right"
    (f / captures.META).write_text(json.dumps({**meta, "hand_side": other}))
    return {
        "no_keypoints": ("hand", "no hand found"),
        "not_touching": ("contact", "hand not touching the object"),
        "no_hand_in_depth": ("hand", "no hand found"),
        "depth_missing": ("open", "depth of grasp.png missing"),
        "depth_8bit": ("open", "must be 16-bit"),
        "sizes": ("open", "mismatched sizes"),
        "wrong_side": ("hand", "hand found"),
    }


def _cli(*args):
    _register_plugins(app)
    return CliRunner().invoke(app, list(map(str, args)))


def test_cli_ingests_good_captures_records_each_bad_one_and_resumes(clips, tmp_path):
    root, bank_dir = tmp_path / "captures", tmp_path / "bank"
    for i, clip in enumerate(clips[:2]):
        write_capture(root / "good" / f"c{i}", clip)
    expected = _bad_captures(root / "bad", clips[2])
    args = ["ingest", "captures", root, "--out", bank_dir, "--hands", "keypoints-file", "-j", 2, "--no-progress"]
    result = _cli(*args)
    assert result.exit_code == 1, result.output
    bank = Bank.open(bank_dir)
    rows = bank.connect().execute("select clip, source, part from bank order by clip").fetchall()
    assert [(c, s) for c, s, _ in rows] == [("good/c0", "capture"), ("good/c1", "capture")]
    (run,) = [p for p in (bank_dir / "runs").iterdir()]
    failures = {r["clip"]: r for r in map(json.loads, (run / jobs.FAILURES_FILE).read_text().splitlines())}
    assert set(failures) == {f"bad/{name}" for name in expected}
    for name, (stage, words) in expected.items():
        assert failures[f"bad/{name}"]["stage"] == stage, failures[f"bad/{name}"]
        assert words in failures[f"bad/{name}"]["error"], failures[f"bad/{name}"]
    again = _cli(*args)
    assert again.exit_code == 0, again.output
    assert "0 ok" in again.output and f"{2 + len(expected)} skipped" in again.output
    assert Bank.open(bank_dir).connect().execute("select count(*) from triplets").fetchone()[0] == 2


def test_cli_runs_as_many_workers_as_asked(clips, tmp_path, monkeypatch):
    asked = []
    real = engines.make_engine
    monkeypatch.setattr(engines, "make_engine", lambda workers, **kw: asked.append(workers) or real(1, **kw))
    write_capture(tmp_path / "captures" / "c0", clips[0])
    for j in (3, 1):
        _cli("ingest", "captures", tmp_path / "captures", "--out", tmp_path / f"bank{j}", "--hands", "keypoints-file",
             "-j", j, "--no-progress")
    assert asked == [3, 1]


def test_cli_refuses_an_unknown_hand_backend_and_a_folder_without_captures(tmp_path):
    (tmp_path / "empty").mkdir()
    assert _cli("ingest", "captures", tmp_path / "empty", "--out", tmp_path / "bank").exit_code == 2
    captures.write_template(tmp_path / "t")
    result = _cli("ingest", "captures", tmp_path, "--out", tmp_path / "bank", "--hands", "nosuch")
    assert result.exit_code == 2 and "nosuch" in result.output


def test_capture_template_documents_the_layout_and_fails_as_a_capture(tmp_path):
    result = _cli("capture-template", tmp_path / "mine" / "mug1")
    assert result.exit_code == 0, result.output
    readme = (tmp_path / "mine" / "mug1" / captures.README).read_text()
    for name in (captures.OBJECT_COLOR, captures.GRASP_COLOR, captures.KEYPOINTS, captures.OBJECT_MASK,
                 *captures.OBJECT_DEPTH, *captures.INTRINSICS):
        assert name in readme
    assert _cli("capture-template", tmp_path / "mine" / "mug1").exit_code == 2  # never overwrites
    (spec,) = captures.find_captures(tmp_path / "mine")
    failure = captures.process_capture(spec, OPTIONS).failure
    assert failure["stage"] == "open" and "object.png" in failure["error"] and "not found" in failure["error"]


def test_the_runtime_registers_its_hand_detector(clips, tmp_path):
    assert "mediapipe" in hand_backends.hand_backend_names()
    with pytest.raises(ValueError, match="installed: .*mediapipe"):
        hand_backends.load_hand_backend("nosuch")
    pytest.importorskip("mediapipe")
    cap = captures.read_capture(write_capture(tmp_path / "c", clips[0], keypoints=None))
    found = hand_backends.load_hand_backend("mediapipe").detect(cap.grasp_rgb, cap.grasp_depth, cap.intrinsics)
    # the parametric hand is no photograph: MediaPipe may see none; whatever it sees comes in membank's terms
    assert all(isinstance(h, hand_backends.DetectedHand) and h.keypoints_2d.shape == (21, 2) for h in found)


def test_view_logs_a_capture_triplet(clips, tmp_path):
    folder = write_capture(tmp_path / "captures" / "c0", clips[0])
    summary = captures.run_captures(tmp_path / "bank", captures.find_captures(tmp_path / "captures"), OPTIONS,
                                    progress=False)
    assert summary.triplets_added == 1
    out = tmp_path / "view.rrd"
    assert viz.save_view(Bank.open(tmp_path / "bank"), out, where="source = 'capture'") == 1
    entities = {chunk.entity_path.lstrip("/") for chunk in RrdReader(str(out)).stream()}
    assert set(viz.TRIPLET_ENTITIES) <= entities
    assert folder.name in Bank.open(tmp_path / "bank").connect().execute("select clip from bank").fetchone()[0]
