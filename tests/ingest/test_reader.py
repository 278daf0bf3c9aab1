"""The HOI4D reader against every pitfall of hoi4d-format.md §8 (one fixture each)."""

import dataclasses
import json
import pickle

import numpy as np
import pytest
from ingest_clips import CLIP, write_drawn

from membank.ingest.contact import MiningOptions, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots, actions, paths, video, writer
from membank.ingest.hoi4d.clip import RAW_MASK_SHIFT
from membank.ingest.hoi4d.pickles import HandPoseError, UnsafePickleError, read_hand_pickle, restricted_loads

OPTS = MiningOptions(crop_size=64)


def _open(root, clip=CLIP, **kw):
    return Hoi4dClip(Hoi4dRoots.discover(root, **kw), clip)


def _comparable(rows):
    return [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items() if k != "image"} for r in rows]


def test_writer_makes_the_real_layout(tmp_path):
    write_drawn(tmp_path)
    clip_dir = tmp_path / CLIP
    for rel in ("align_rgb/image.mp4", "align_depth/depth_video.avi", "2Dseg/mask/00000.png", "3Dseg/output.log",
                "action/color.json"):
        assert (clip_dir / rel).is_file(), rel
    assert (tmp_path / "camera_params/ZY20210800001/intrin.npy").is_file()
    pickles = sorted((tmp_path / "handpose/refinehandpose_right" / CLIP).iterdir())
    assert pickles and all(p.stem.isdigit() and not p.stem.startswith("0") or p.stem == "0" for p in pickles)
    import av

    with av.open(str(clip_dir / "align_rgb/image.mp4")) as c:
        assert c.streams.video[0].average_rate == 15 and c.streams.video[0].codec_context.name == "h264"
    with av.open(str(clip_dir / "align_depth/depth_video.avi")) as c:
        assert c.streams.video[0].codec_context.name == "ffv1"
        assert c.streams.video[0].codec_context.pix_fmt == "gray16le"
    log = (clip_dir / "3Dseg/output.log").read_text().splitlines()
    assert log[0] == "0 0 1" and len(log) == 5 * 30


def test_split_layout_and_current_hand_tree_give_the_same_triplets(tmp_path):
    write_drawn(tmp_path / "merged")
    write_drawn(tmp_path / "split", layout="split", hand_tree="Hand_pose")
    assert (tmp_path / "split/HOI4D_depth_video" / CLIP / "align_depth/depth_video.avi").is_file()
    assert (tmp_path / "split/Hand_pose/handpose_right_hand" / CLIP).is_dir()
    merged = mine_clip(_open(tmp_path / "merged"), OPTS).rows
    split = mine_clip(_open(tmp_path / "split"), OPTS).rows
    assert len(merged) == 1 and _comparable(merged) == _comparable(split)
    # roots given one by one, as separate downloads
    s = tmp_path / "split"
    explicit = _open(s, rgb=s / "HOI4D_release",
                     depth=s / "HOI4D_depth_video", annotations=s / "HOI4D_annotations", hands=s, camera_params=s)
    assert _comparable(mine_clip(explicit, OPTS).rows) == _comparable(merged)


@pytest.mark.parametrize("names", ["plain", "padded"])
def test_objpose_file_names(tmp_path, names):
    obj = {"id": 1, "label": "Watercup", "2dBox": {"camera1": []}, "center": {"x": 0.1, "y": 0.0, "z": 0.6},
           "rotation": {"x": 0.0, "y": 0.0, "z": np.pi / 2}, "dimensions": {"length": 0.1, "width": 0.1,
                                                                            "height": 0.12}, "properties": {}}
    write_drawn(tmp_path, objposes={t: [obj] for t in range(30)}, objpose_names=names)
    expected = "objpose/7.json" if names == "plain" else "objpose/00007.json"
    assert (tmp_path / CLIP / expected).is_file()
    # frameId inside a file may disagree with its name: the name wins
    doc = json.loads((tmp_path / CLIP / expected).read_text())
    doc["frameId"] = 28
    (tmp_path / CLIP / expected).write_text(json.dumps(doc))
    poses = _open(tmp_path).objpose(7)
    assert len(poses) == 1 and poses[0].label == "Watercup"
    assert np.allclose(poses[0].t, [0.1, 0.0, 0.6])
    assert np.allclose(poses[0].R @ [1, 0, 0], [0, 1, 0], atol=1e-9)
    assert _open(tmp_path).objpose(31) is None


@pytest.mark.parametrize(
    "variant",
    [dict(action_schema="B"), dict(clock_scale=0.5), dict(action_schema="B", clock_scale=0.5),
     dict(write_duration=False)],
    ids=["schema-B", "10s-clock", "schema-B-10s-clock", "no-duration"],
)
def test_action_json_variants_give_the_same_frames(tmp_path, variant):
    write_drawn(tmp_path / "a")
    write_drawn(tmp_path / "b", **variant)
    assert _open(tmp_path / "a").events() == _open(tmp_path / "b").events()
    doc = json.loads((tmp_path / "b" / CLIP / "action/color.json").read_text())
    assert ("markResult" in doc) == (variant.get("action_schema") == "B")


def test_event_names_match_case_insensitively():
    doc = {"info": {"Duration": 10.0}, "events": [
        {"event": "REACHOUT", "startTime": 0, "endTime": 2}, {"event": "grasp", "startTime": 2, "endTime": 4},
        {"event": "Pick up", "startTime": 4, "endTime": 6}, {"event": "rest", "startTime": 6, "endTime": 7},
        {"event": "turn&on&the&switch", "startTime": 7, "endTime": 10}]}
    events = actions.parse_events(doc, 300)
    assert [(e.start, e.end) for e in events] == [(0, 60), (60, 120), (120, 180), (180, 210), (210, 300)]
    windows = actions.interaction_windows(events)
    assert [(w.event, w.start, w.end, w.events) for w in windows] == [
        ("grasp", 60, 180, ("grasp", "Pick up")), ("turn&on&the&switch", 210, 300, ("turn&on&the&switch",))]


@pytest.mark.parametrize(("text", "message"), [("", "empty action file"), ("{}", "no 'events'"),
                                               ('{"events": []}', "event list is empty"), ("[1", "not valid JSON")])
def test_bad_action_files(tmp_path, text, message):
    p = tmp_path / "color.json"
    p.write_text(text)
    with pytest.raises(actions.ActionError, match=message):
        actions.read_events(p, 300)


def test_camera_log_is_camera_to_world(tmp_path):
    c = write_drawn(tmp_path, draw=dict(camera_shift=0.1))
    poses = _open(tmp_path).camera_poses()
    assert poses.shape == (30, 4, 4)
    assert np.allclose(poses[0], np.eye(4)) and np.allclose(poses, c.camera_poses, atol=1e-7)


def test_depth_is_decoded_as_16_bit(tmp_path):
    c = write_drawn(tmp_path)
    d = _open(tmp_path).depth([3, 17])
    assert d[17].dtype == np.float32
    assert np.abs(d[17] - c.depth[17]).max() <= 0.0005 + 1e-6
    assert np.unique(d[17]).size > 255 or np.abs(np.diff(np.unique(d[17]))).min() < 0.004


def test_8_bit_depth_video_is_rejected(tmp_path):
    write_drawn(tmp_path, depth_pix_fmt="gray")
    with pytest.raises(video.VideoError, match="not 16-bit"):
        _open(tmp_path).depth([3])


def test_decoded_frame_folders(tmp_path):
    c = write_drawn(tmp_path / "dec", rgb_format="jpg", depth_format="png")
    assert (tmp_path / "dec" / CLIP / "align_rgb/00012.jpg").is_file()
    clip = _open(tmp_path / "dec")
    assert np.abs(clip.depth([12])[12] - c.depth[12]).max() <= 0.0005 + 1e-6
    assert np.abs(clip.rgb([12])[12].astype(int) - c.frames[12]).mean() < 8
    write_drawn(tmp_path / "vid")
    assert len(mine_clip(clip, OPTS).rows) == len(mine_clip(_open(tmp_path / "vid"), OPTS).rows) == 1


def test_only_needed_frames_are_decoded(tmp_path, monkeypatch):
    write_drawn(tmp_path)
    asked = []
    real = video.read_video_frames

    def spy(path, frames, kind="rgb"):
        frames = list(frames)
        asked.append((kind, frames))
        return real(path, frames, kind)

    monkeypatch.setattr(video, "read_video_frames", spy)
    clip = _open(tmp_path)
    assert len(mine_clip(clip, OPTS).rows) == 1
    # depth at the contact frame (lifting) and at the source frame (the unoccluded surface), RGB at the source
    assert sorted(asked) == [("depth", [11]), ("depth", [12]), ("rgb", [11])]
    assert len(clip._masks) < 30
    asked.clear()
    assert len(mine_clip(_open(tmp_path), dataclasses.replace(OPTS, source_surface=False)).rows) == 1
    assert sorted(asked) == [("depth", [12]), ("rgb", [11])]


def test_raw_masks_of_cameras_2_to_4_are_shifted_onto_rgb(tmp_path):
    clip = "ZY20210800003/H3/C2/N01/S100/s01/T1"
    c = write_drawn(tmp_path / "shifted", clip=clip, mask_folder="shift_mask")
    # a raw `mask` folder holds masks offset from RGB by the inverse of the official correction
    dx, dy = (round(v * 160 / 1920) for v in RAW_MASK_SHIFT["ZY20210800003"])
    raw = np.roll(c.masks, (-dy, -dx), axis=(1, 2))
    writer.write_clip(tmp_path / "raw", clip, c.frames, c.depth, raw, c.hands, c.events, c.intrinsics,
                      options=writer.WriterOptions(mask_folder="mask"))
    got = _open(tmp_path / "raw", clip).mask(12)
    inner = (slice(5, -5), slice(5, -5))
    assert np.array_equal(got[inner], c.masks[12][inner])
    assert np.array_equal(_open(tmp_path / "shifted", clip).mask(12), c.masks[12])


def test_sparse_and_malformed_pickles(tmp_path):
    # pickles only every third frame, and the contact frame's pickle is malformed (poseCoeff of shape (1,))
    c = write_drawn(tmp_path, draw=dict(pickle_frames=set(range(0, 30, 3)) | {13}))
    hand_dir = tmp_path / "handpose/refinehandpose_right" / CLIP
    good = pickle.loads((hand_dir / "12.pickle").read_bytes())
    (hand_dir / "12.pickle").write_bytes(pickle.dumps({**good, "poseCoeff": np.zeros(1, np.float32)}, protocol=2))
    with pytest.raises(HandPoseError, match=r"'poseCoeff' has shape \(1,\)"):
        read_hand_pickle(hand_dir / "12.pickle")
    clip = _open(tmp_path)
    assert clip.hand_frames("right") == sorted(set(range(0, 30, 3)) | {13})
    mined = mine_clip(clip, OPTS)
    assert [r["contact_frame"] for r in mined.rows] == [13]
    assert any("12.pickle" in w and "poseCoeff" in w for w in mined.warnings)
    hp = clip.hand("right", 13)
    assert 0.3 < hp.trans[2] < 0.8  # metres
    assert np.allclose(hp.kps2d, c.hands["right"][13]["kps2D"])


def test_restricted_unpickler():
    import os

    data = {"kps2D": np.zeros((21, 2), np.float32), "meta": [1, 2.5, "x", (3, None)], "s": np.float64(2.0)}
    for protocol in (2, 4, 5):
        back = restricted_loads(pickle.dumps(data, protocol=protocol))
        assert back["meta"] == [1, 2.5, "x", (3, None)] and back["kps2D"].shape == (21, 2)

    class Exploit:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    with pytest.raises(UnsafePickleError, match="posix.system|os.system"):
        restricted_loads(pickle.dumps({"kps2D": Exploit()}), "evil.pickle")

    with pytest.raises(UnsafePickleError, match="builtins.eval"):
        restricted_loads(b"cbuiltins\neval\n(S'1+1'\ntR.")
    from pathlib import PurePosixPath

    with pytest.raises(UnsafePickleError, match="PurePosixPath"):
        restricted_loads(pickle.dumps({"kps2D": PurePosixPath("/etc")}))
    with pytest.raises(HandPoseError, match="not a readable pickle"):
        restricted_loads(b"\x80\x02}q\x00(X")


def test_category_without_public_name_is_still_mined(tmp_path):
    clip = "ZY20210800002/H2/C10/N01/S100/s01/T1"
    write_drawn(tmp_path, clip=clip, mask_folder="shift_mask")
    rows = mine_clip(_open(tmp_path, clip), OPTS).rows
    assert [(r["category"], r["category_id"], r["task"]) for r in rows] == [("C10", "C10", "")]


def test_find_clips_in_both_layouts(tmp_path):
    write_drawn(tmp_path, clip=CLIP)
    write_drawn(tmp_path, clip="ZY20210800004/H4/C5/N11/S20/s03/T2", layout="split")
    found = Hoi4dRoots.discover(tmp_path).find_clips()
    assert [str(c) for c in found] == [CLIP, "ZY20210800004/H4/C5/N11/S20/s03/T2"]
    lst = writer.write_release_list(tmp_path / "release.txt", [CLIP, CLIP, "ZY20210800004/H4/C5/N11/S20/s03/T2"])
    assert lst.read_bytes().count(b"\r\n") == 3
    assert [str(c) for c in paths.read_clip_list(lst)] == [CLIP, "ZY20210800004/H4/C5/N11/S20/s03/T2"]


def test_seeking_returns_exactly_the_asked_frames(tmp_path):
    # each frame shows its own index as the position of a bright column and as its depth
    n, h, w = 75, 48, 64
    frames = np.zeros((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    for t in range(n):
        frames[t, :, (t * 7) % w] = 255
        depth[t] = 0.5 + t / 1000
    from membank.camera import Intrinsics

    K = Intrinsics(50, 50, 31.5, 23.5, w, h)
    writer.write_clip(tmp_path, CLIP, frames, depth, np.zeros((n, h, w), np.uint8), {}, [], K)
    rgb_path = tmp_path / CLIP / "align_rgb/image.mp4"
    depth_path = tmp_path / CLIP / "align_depth/depth_video.avi"
    for wanted in ([0], [74], [3, 40, 41, 70], [60, 2, 33], list(range(0, 75, 5))):
        got = video.read_video_frames(rgb_path, wanted)
        assert sorted(got) == sorted(set(wanted))
        for t, img in got.items():
            assert int(np.argmax(img[..., 0].mean(axis=0))) == (t * 7) % w, t
        got_d = video.read_video_frames(depth_path, wanted, "depth")
        assert {t: int(d[0, 0]) for t, d in got_d.items()} == {t: 500 + t for t in wanted}
    with pytest.raises(video.VideoError, match="past the end"):
        video.read_video_frames(rgb_path, [75])
