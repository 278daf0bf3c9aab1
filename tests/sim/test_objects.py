import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from pipeline.sim import catalog
from pipeline.sim.hand_model import GRASP_TYPES
from pipeline.sim.objects import PARAMETER_RANGES, build_object
from pipeline.sim.render import Camera, kinect2_intrinsics, render

CATEGORIES = list(catalog.categories())


def test_tables_cover_the_issue_and_split():
    cats = catalog.categories()
    for name in ("mug", "bottle", "hammer", "kettle", "bucket", "knife", "stapler", "bowl"):
        assert cats[name].split == "seen"
    assert len(catalog.unseen_categories()) == 2
    # HOI4D ids: official where HOI4D has the category; palette 2 is never an object part.
    assert cats["mug"].hoi4d_id == "C2" and cats["bucket"].hoi4d_id == "C8" and cats["stapler"].hoi4d_id == "C18"
    assert cats["bucket"].left_hand_index == 6 and cats["bucket"].part("handle").palette_index == 3
    assert cats["stapler"].part("lid").palette_index == 4
    for c in cats.values():
        assert all(q.palette_index not in (0, catalog.RIGHT_HAND_INDEX, c.left_hand_index) for q in c.parts)
        assert c.parts[0].palette_index == 1
    with pytest.raises(ValueError, match="unknown synthetic category 'teapot'"):
        catalog.category("teapot")


@pytest.mark.parametrize("name", CATEGORIES)
def test_every_part_is_a_labelled_link_and_segmentation_recovers_it(client, name):
    model = build_object(name, rng=5)
    assert model.part_names == [q.part for q in catalog.category(name).parts]
    assert 0.03 < model.mass < 1.5
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", 0.7).as_matrix()
    pose[:3, 3] = [0.3, -0.2, 0.1]
    obj = model.spawn(client, pose)
    assert p.getNumJoints(obj.body_id, physicsClientId=client) == len(model.parts) - 1
    # Link −1 is the first part; links 0… the others, in table order (PyBullet has no link names for
    # bodies built in code, so the SpawnedObject carries the map).
    assert obj.part_of_link == {i - 1: q for i, q in enumerate(model.part_names)}
    assert all(obj.link_of_part[part] == link for link, part in obj.part_of_link.items())
    np.testing.assert_allclose(obj.pose(), pose, atol=1e-6)
    # Each part shows up in the segmentation of some view.
    lo, hi = model.bounds()
    centre = pose[:3, :3] @ ((lo + hi) / 2) + pose[:3, 3]
    seen = dict.fromkeys(model.part_names, 0)
    for az in (0.0, 1.6, 3.2, 4.8):
        eye = centre + 0.45 * np.array([np.cos(az) * 0.7, np.sin(az) * 0.7, 0.7])
        frame = render(client, Camera.look_at(kinect2_intrinsics(320, 180), eye, centre))
        for key, mask in obj.part_masks(frame.body, frame.link).items():
            seen[key.split("/")[1]] += int(mask.sum())
        assert obj.mask(frame.body).sum() == sum(m.sum() for m in obj.part_masks(frame.body, frame.link).values())
    assert all(v > 10 for v in seen.values()), seen
    # Plausible dynamics: every link has friction, the body has the model's mass.
    masses = [p.getDynamicsInfo(obj.body_id, link, physicsClientId=client)[0] for link in obj.part_of_link]
    np.testing.assert_allclose(sum(masses), model.mass, rtol=1e-6)
    for link in obj.part_of_link:
        assert p.getDynamicsInfo(obj.body_id, link, physicsClientId=client)[1] >= 0.5
    for g in model.grasps:
        assert g.part in model.part_names and g.grasp_type in GRASP_TYPES


def test_dimensions_follow_the_parameters():
    mug = build_object("mug", radius=0.04, height=0.1, handle_radius=0.025, handle_tube=0.006)
    lo, hi = mug.bounds("body")
    np.testing.assert_allclose(hi - lo, [0.08, 0.08, 0.1], atol=1e-9)
    assert lo[2] == pytest.approx(0.0)
    assert mug.dimensions[0] == pytest.approx(0.08 + 0.8 * 0.025 + 0.006, abs=2e-3)
    bottle = build_object("bottle", height=0.2, radius=0.03)
    assert bottle.dimensions[2] == pytest.approx(0.2) and bottle.dimensions[0] == pytest.approx(0.06)
    hammer = build_object("hammer", handle_length=0.25, head_length=0.1, head_size=0.025)
    lo, hi = hammer.bounds("handle")
    assert hi[0] - lo[0] == pytest.approx(0.25) and hammer.dimensions[1] == pytest.approx(0.1)
    bowl = build_object("bowl", radius=0.07, height=0.05)
    assert bowl.dimensions[2] == pytest.approx(0.05, abs=2e-3) and bowl.dimensions[0] == pytest.approx(0.14, abs=0.01)
    # The footprint is centred and sits on z = 0 for every category.
    for name in CATEGORIES:
        lo, hi = build_object(name, rng=1).bounds()
        assert abs(lo[0] + hi[0]) < 1e-9 and abs(lo[1] + hi[1]) < 1e-9 and abs(lo[2]) < 1e-9
    with pytest.raises(ValueError, match="unknown mug parameters"):
        build_object("mug", depth=0.1)


def test_sampling_is_seeded_and_within_ranges():
    a, b, c = build_object("kettle", rng=7), build_object("kettle", rng=7), build_object("kettle", rng=8)
    assert a.params == b.params and [q.rgba for q in a.parts] == [q.rgba for q in b.parts]
    assert a.params != c.params
    for k, (lo, hi) in PARAMETER_RANGES["kettle"].items():
        assert lo <= a.params[k] <= hi


@pytest.mark.parametrize("name", CATEGORIES)
def test_objects_rest_on_a_table(client, name):
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    p.createMultiBody(0, plane, physicsClientId=client)
    obj = build_object(name, rng=2).spawn(client, np.eye(4) @ np.diag([1, 1, 1, 1.0]))
    start = obj.pose()
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    end = obj.pose()
    assert np.linalg.norm(end[:3, 3] - start[:3, 3]) < 0.03
    assert end[2, 2] > 0.95  # still upright
    lo = p.getAABB(obj.body_id, -1, physicsClientId=client)[0]
    assert lo[2] > -0.005
