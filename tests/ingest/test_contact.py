"""Contact mining on drawn clips whose contact is known."""

import numpy as np
from ingest_clips import CLIP, write_drawn

from membank import hand, schema
from membank.ingest import contact
from membank.ingest.contact import MiningOptions, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots, drawn


def _mine(root, clip=CLIP, **opts):
    mined = mine_clip(Hoi4dClip(Hoi4dRoots.discover(root), clip), MiningOptions(**opts))
    return mined.rows, mined.warnings


def _to_source_px(row):
    """Contact points of a row back in source-frame pixels (inverse of the crop resize)."""
    box = row["crop_box"]
    s = row["image_width"] / (box[2] - box[0])
    return (row["contact_points"] + 0.5) / s - 0.5 + box[:2]


# m: mined points lie within this of a fixture contact (the contact spacing plus a finger's radius).
_NEAR = 0.015


def _check_known_contact(c: drawn.DrawnClip, row, root):
    t_c, t_0 = row["contact_frame"], row["source_frame"]
    assert t_c == c.contact_frame
    assert t_0 < t_c
    # the mined points lie on the object in the source frame, within a few pixels of the fixture's contacts
    src = _to_source_px(row)
    obj_mask = c.masks[t_0] == 1
    iu, iv = np.round(src).astype(int).T
    assert obj_mask[iv, iu].all()
    truth = c.contact_pixels(t_0)
    d = np.linalg.norm(src[:, None] - truth[None], axis=-1)
    assert len(src) == 5
    # every point lies near a fixture contact, and two of them (the seeds: the thumb and index tips) on one
    assert (d.min(axis=0) < 1.0).sum() >= 2
    assert d.min(axis=1).max() < _NEAR * c.intrinsics.fx / drawn.OBJECT_DEPTH
    # the stored mask is the object, crop-sized; the stored crop shows the unoccluded object
    m = schema.decode_mask(row["object_mask"])
    assert m.shape == (row["image_height"], row["image_width"])
    import cv2

    near_mask = cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # resize rounding
    cu, cv = np.clip(np.round(row["contact_points"]).astype(int), 0, m.shape[0] - 1).T
    assert near_mask[cv, cu].all()
    img = schema.decode_image(row["image"])
    red = (img[..., 0] > 150) & (img[..., 1] < 90)
    assert (red & m).sum() > 0.8 * m.sum()
    # keypoints: the pickle's kps2D, 3-D on their rays, gesture = canonicalize(keypoints_3d)
    assert np.array_equal(row["keypoints_2d"], c.hands["right"][t_c]["kps2D"])
    assert np.allclose(c.intrinsics.project(row["keypoints_3d"]), row["keypoints_2d"], atol=1e-3)
    assert np.allclose(row["gesture"], hand.canonicalize(row["keypoints_3d"], "right"), atol=1e-6)
    assert np.allclose(np.asarray(row["intrinsics"]).reshape(3, 3), c.intrinsics.matrix)


def test_known_contact_static_camera(tmp_path):
    c = write_drawn(tmp_path)
    rows, warnings = _mine(tmp_path, crop_size=96)
    assert len(rows) == 1, warnings
    row = rows[0]
    _check_known_contact(c, row, tmp_path)
    assert (row["event"], row["part"], row["part_index"], row["hand_side"]) == ("Grasp", "Mug", 1, "right")
    assert row["source_frame"] == c.contact_frame - 1  # the latest frame with the hand off the object
    assert row["image_width"] == 96 and row["keypoints_3d_source"] == "depth"


def test_known_contact_moving_camera(tmp_path):
    # the camera slides 12 cm over the clip: the points must be carried through output.log's poses
    c = write_drawn(tmp_path, draw=dict(camera_shift=0.12, num_frames=30))
    rows, warnings = _mine(tmp_path, crop_size=0, max_lookback=None)
    assert len(rows) == 1, warnings
    shift_px = np.abs(c.contact_pixels(rows[0]["source_frame"]) - c.contact_pixels(c.contact_frame)).max()
    assert shift_px > 1.0
    _check_known_contact(c, rows[0], tmp_path)


def test_left_hand_uses_the_categorys_left_label(tmp_path):
    clip = "ZY20210800001/H1/C20/N01/S100/s01/T1"  # Chair: left hand is palette index 3
    c = write_drawn(tmp_path, clip=clip, draw=dict(side="left"))
    rows, _ = _mine(tmp_path, clip)
    assert [r["hand_side"] for r in rows] == ["left"]
    assert rows[0]["category"] == "Chair"
    assert np.allclose(rows[0]["gesture"], hand.canonicalize(rows[0]["keypoints_3d"], "left"), atol=1e-6)
    assert np.array_equal(rows[0]["keypoints_2d"], c.hands["left"][rows[0]["contact_frame"]]["kps2D"])


def test_no_contact_and_no_unoccluded_frame_are_warnings(tmp_path):
    c = write_drawn(tmp_path, draw=dict(contact_frame=12))
    # events that end before the hand arrives: no contact in the window
    from membank.ingest.hoi4d import writer

    writer.write_clip(tmp_path / "early", CLIP, c.frames, c.depth, c.masks, c.hands,
                      [writer.Event("Reachout", 0, 5), writer.Event("Grasp", 5, 9), writer.Event("rest", 9, 30)],
                      c.intrinsics)
    rows, warnings = _mine(tmp_path / "early")
    assert rows == [] and any("no contact in the right-hand window 'Grasp'" in w for w in warnings)
    rows, warnings = _mine(tmp_path, max_lookback=0)
    assert rows == [] and any("no unoccluded frame" in w for w in warnings)


def test_crop_helpers():
    opt = MiningOptions(crop_scale=1.0, min_crop_fraction=0.0)
    assert contact.square_crop_box((10, 20, 30, 60), 100, opt) == (0, 20, 40, 60)
    img = np.arange(25, dtype=np.uint8).reshape(5, 5)
    out = contact.crop_with_padding(img, (-2, 3, 2, 7))
    assert out.shape == (4, 4)
    assert out[0, 2:].tolist() == [15, 16] and out[:, :2].sum() == 0 and out[2:, :].sum() == 0
    m = np.zeros((10, 10), bool)
    m[4:6, 4:6] = True
    assert contact.snap_to_mask(np.array([[0.0, 0.0], [4.0, 5.0], [20.0, 5.0]]), m).tolist() == [
        [4, 4], [4, 5], [5, 5]]


def test_moved_rigid_object_is_followed_through_objpose(tmp_path):
    from membank.ingest.hoi4d import writer

    # The camera file says "static" but the object moves in the camera frame (as when it is picked up):
    # only the per-frame objpose can carry the contact points back to the source frame.
    c = drawn.draw_clip(camera_shift=0.5, pickle_frames=set(range(30)), approach=2.0)
    centre_world = np.array([(c.object_box_world[0] + c.object_box_world[2]) / 2,
                             (c.object_box_world[1] + c.object_box_world[3]) / 2, drawn.OBJECT_DEPTH])
    objposes = {}
    for t, pose in enumerate(c.camera_poses):
        centre = np.linalg.inv(pose)[:3] @ np.append(centre_world, 1.0)
        objposes[t] = [{"id": 1, "label": "Watercup", "center": dict(zip("xyz", centre.tolist(), strict=True)),
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "dimensions": {"length": 0.12, "width": 0.14, "height": 0.1}}]
    for name, poses in (("with", objposes), ("without", None)):
        writer.write_clip(tmp_path / name, CLIP, c.frames, c.depth, c.masks, c.hands, c.events, c.intrinsics,
                          camera_poses=None, objposes=poses)
    errors = {}
    for name in ("with", "without"):
        rows, _ = _mine(tmp_path / name, crop_size=0)
        src = _to_source_px(rows[0])
        truth = c.contact_pixels(rows[0]["source_frame"])
        errors[name] = np.linalg.norm(src[:, None] - truth[None], axis=-1).min(axis=1).max()
    near = _NEAR * c.intrinsics.fx / drawn.OBJECT_DEPTH
    assert errors["with"] < near < errors["without"], errors


def test_a_window_that_cannot_be_mined_is_a_warning_not_a_failure(tmp_path):
    from membank.ingest.hoi4d import writer

    c = drawn.draw_clip()
    depth = c.depth.copy()
    depth[c.masks == 2] = 0.0  # no depth reading anywhere on the hand: its joints cannot be lifted
    writer.write_clip(tmp_path, CLIP, c.frames, depth, c.masks, c.hands, c.events, c.intrinsics)
    rows, warnings = _mine(tmp_path)
    assert rows == []
    assert any("skipped the right-hand window 'Grasp'" in w and "no depth readings on the hand" in w for w in warnings)


def test_both_hands_of_one_clip_give_one_triplet_each(tmp_path):
    clip = "ZY20210800001/H1/C20/N01/S100/s01/T1"  # Chair: right hand 2, left hand 3
    c = write_drawn(tmp_path, clip=clip, draw=dict(two_hands=True, width=192, height=120))
    assert (c.masks[c.contact_frame] == 2).any() and (c.masks[c.contact_frame] == 3).any()
    rows, warnings = _mine(tmp_path, clip, crop_size=0)
    assert sorted(r["hand_side"] for r in rows) == ["left", "right"], warnings
    for row in rows:
        side = row["hand_side"]
        assert np.array_equal(row["keypoints_2d"], c.hands[side][row["contact_frame"]]["kps2D"])
        src = _to_source_px(row)
        truth = c.contact_pixels(row["source_frame"], side)
        near = _NEAR * c.intrinsics.fx / drawn.OBJECT_DEPTH
        assert np.linalg.norm(src[:, None] - truth[None], axis=-1).min(axis=1).max() < near, side
        assert np.allclose(row["gesture"], hand.canonicalize(row["keypoints_3d"], side), atol=1e-6)


def _plane_and_pinch():
    """A flat object 0.5 m away filling a 200×200 view (v < 100: the cap, v ≥ 100: the body, one palette index)
    and a pinch: thumb and index tips 8 mm in front of the cap, the other fingers curled with their middle
    phalanges 3 mm from the body (brushing it) and their tips 4 cm off it."""
    from membank.camera import Intrinsics

    K = Intrinsics(500.0, 500.0, 99.5, 99.5, 200, 200)
    depth = np.full((200, 200), 0.5, np.float32)
    j = np.zeros((21, 3))
    j[hand.WRIST] = (0.0, 0.0, 0.40)
    for k, (name, chain) in enumerate(hand.FINGERS.items()):
        x = -0.02 + 0.01 * k
        if name in ("thumb", "index"):
            j[list(chain)] = [(x, 0.0, 0.45), (x, -0.01, 0.48), (x, -0.02, 0.488), (x, -0.03, 0.492)]
        else:
            j[list(chain)] = [(x, 0.0, 0.45), (x, 0.03, 0.497), (x, 0.05, 0.497), (x, 0.06, 0.46)]
    return K, depth, j


def test_surface_contacts_follow_the_touching_fingertips_not_the_brushing_fingers():
    K, depth, joints = _plane_and_pinch()
    opt = MiningOptions()
    surface = contact.touching_surface(np.ones((200, 200), bool), depth, K, joints, opt)
    vs, _ = np.nonzero(surface)
    assert (vs < 100).any() and (vs >= 100).any()  # both regions lie within the contact distance
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points
    assert (uv[:, 1] < 100).all()  # all on the cap, where the thumb and index tips are
    # the rule matters: the surface nearest the skeleton as a whole is the body under the curled fingers
    points = K.deproject(np.argwhere(surface)[:, ::-1].astype(float), 0.5)
    from scipy.spatial import cKDTree

    nearest = np.argmin(cKDTree(contact._bone_points(joints)).query(points)[0])
    assert np.argwhere(surface)[nearest, 0] >= 100
    xyz = K.deproject(uv, 0.5)
    gaps = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)[np.triu_indices(len(uv), 1)]
    assert gaps.min() >= opt.contact_spacing - 1e-9


def test_surface_contacts_seed_at_thumb_and_index_not_at_a_curled_tip_held_on_the_part_below():
    K, depth, joints = _plane_and_pinch()
    # lifting held the hidden, curled middle fingertip at the body's face: nearer the surface than the index
    joints[hand.MIDDLE_TIP] = (0.0, 0.04, 0.497)
    opt = MiningOptions()
    surface = contact.touching_surface(np.ones((200, 200), bool), depth, K, joints, opt)
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points
    assert (uv[:, 1] < 100).all()  # on the cap, where the thumb and index pinch
    tips = K.project(joints[[hand.THUMB_TIP, hand.INDEX_TIP]])
    assert np.linalg.norm(uv[:2] - tips, axis=1).max() < 2.0


def test_surface_contacts_grow_between_thumb_and_index_not_past_the_thumb_onto_the_part_below():
    K, depth, joints = _plane_and_pinch()
    surface = np.zeros((200, 200), bool)
    surface[72:100, 87:113] = True  # the touched cap, 2.6 × 2.8 cm
    surface[100:140, 60:140] = True  # the neck and shoulder below it, touched by the thumb's side
    joints[hand.THUMB_TIP] = K.deproject(np.array([[95.0, 98.0]]), np.array([0.492]))[0]  # at the cap's lower edge
    joints[hand.INDEX_TIP] = K.deproject(np.array([[108.0, 74.0]]), np.array([0.492]))[0]  # across the cap
    opt = MiningOptions()
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points
    assert (uv[:, 1] < 100).all()  # nearest either tip, one point went 1 cm below the thumb
    xyz = K.deproject(uv, 0.5)
    gaps = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)[np.triu_indices(len(uv), 1)]
    assert gaps.min() >= opt.contact_spacing - 1e-9


def test_surface_contacts_take_the_index_by_its_ray_where_lifting_put_it_behind_the_part():
    K, depth, joints = _plane_and_pinch()
    surface = np.zeros((200, 200), bool)
    surface[72:100, 87:113] = True  # the pinched cap
    surface[100:140, 60:140] = True  # the neck and shoulder below it
    joints[hand.THUMB_TIP] = K.deproject(np.array([[95.0, 98.0]]), np.array([0.492]))[0]  # at the cap's lower edge
    joints[hand.INDEX_TIP] = K.deproject(np.array([[108.0, 74.0]]), np.array([0.55]))[0]  # 5 cm behind the cap
    opt = MiningOptions()
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points
    assert np.linalg.norm(uv[1] - (108, 74)) < 2.0  # the index's seed: where its ray meets the cap
    assert (uv[:, 1] < 100).all()  # growing round the thumb alone put two points on the neck
    # the ray is the lifting camera's: from a camera 10 cm to the right it meets the cap 9 mm farther right
    moved = contact.surface_contact_points(surface, depth, K, joints, opt, eye=np.array([0.1, 0.0, 0.0]))
    assert moved[1, 0] >= uv[1, 0] + 3


def _hook_through_a_loop():
    """A hook seen from the palm's side: four fingers along +y 0.5 m away, proximal phalanges straight, the
    middle and distal phalanges curled towards the camera (the palm side) round a bar 12 mm in front of the
    proximal phalanges (v < 110); behind them, 5 mm off, the body the fingers pass (v ≥ 110). The thumb is
    off the object, and no fingertip is within the contact distance of either."""
    from membank.camera import Intrinsics

    K = Intrinsics(500.0, 500.0, 99.5, 99.5, 200, 200)
    depth = np.full((200, 200), 0.5, np.float32)
    surface = np.zeros((200, 200), bool)
    surface[90:110, 80:120], depth[90:110, 80:120] = True, 0.488
    surface[110:125, 80:120], depth[110:125, 80:120] = True, 0.505
    j = np.zeros((21, 3))
    j[hand.WRIST] = (0.0, -0.09, 0.50)
    for k, (name, chain) in enumerate(hand.FINGERS.items()):
        if name == "thumb":
            j[list(chain)] = [(-0.03, -0.06, 0.47), (-0.04, -0.04, 0.44), (-0.045, -0.03, 0.43), (-0.05, -0.02, 0.42)]
        else:
            x = -0.015 + 0.01 * (k - 1)
            j[list(chain)] = [(x, -0.01, 0.50), (x, 0.025, 0.50), (x, 0.04, 0.488), (x, 0.04, 0.47)]
    return K, depth, surface, j


def test_surface_contacts_of_a_hook_grow_on_the_palm_side_of_the_fingers_not_onto_the_part_behind():
    K, depth, surface, joints = _hook_through_a_loop()
    opt = MiningOptions()
    assert contact.touching_surface(surface, depth, K, joints, opt).sum() == surface.sum()
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points
    assert (uv[:, 1] < 110).all()  # on the bar the fingers curl round
    # the rule matters: the surface nearest the bones is the body behind them
    vs, us = np.nonzero(surface)
    points = K.deproject(np.stack([us, vs], axis=1).astype(float), depth[vs, us])
    from scipy.spatial import cKDTree

    assert vs[np.argmin(cKDTree(contact._bone_points(joints)).query(points)[0])] >= 110
    assert not contact.on_palm_side(points, joints)[vs >= 110].any()


def test_surface_contacts_without_a_touching_tip_use_the_whole_hand():
    K, depth, joints = _plane_and_pinch()
    joints[[hand.THUMB_TIP, hand.INDEX_TIP], 2] = 0.45  # no tip within the contact distance: a hook
    opt = MiningOptions()
    surface = contact.touching_surface(np.ones((200, 200), bool), depth, K, joints, opt)
    uv = contact.surface_contact_points(surface, depth, K, joints, opt)
    assert len(uv) == opt.num_contact_points and (uv[:, 1] >= 100).any()
    assert not contact.touching_surface(np.ones((200, 200), bool), np.zeros_like(depth), K, joints, opt).any()


def test_contacted_part_prefers_pixels_touching_in_3d():
    labels = np.ones((10, 10), np.uint8)
    labels[:, 5:] = 4  # a lid (4) beside the base (1)
    component = np.ones((10, 10), bool)
    beside = np.zeros((10, 10), bool)
    beside[:, 3:] = True  # in the image the hand lies mostly over the lid
    touched = np.zeros((10, 10), bool)
    touched[:, 3:6] = True  # in 3-D it touches mostly the base
    assert contact.contacted_part(labels, touched, beside, component) == 1
    assert contact.contacted_part(labels, np.zeros_like(touched), beside, component) == 4
    with np.testing.assert_raises(ValueError):
        contact.contacted_part(labels, touched & False, beside & False, component & False)
