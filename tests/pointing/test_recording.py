import numpy as np

from pipeline.grasp import Grasp
from pipeline.grasp_recording import GraspRecorder, RetrievedView, gripper_strips
from pipeline.observation import HandPose
from pipeline.pointing import locate_target
from pipeline.testing.pointing_scenes import INTRINSICS, Scene, observation, pointing_hand


def _entities(path):
    from rerun.chunk import RrdReader

    return {chunk.entity_path for chunk in RrdReader(str(path)).stream()}


def test_every_stage_is_recorded(tmp_path):
    obs = observation(Scene(boxes=[(np.array([-0.05, 0.05, 0.65]), np.array([0.05, 0.2, 0.75]))]))
    kp = pointing_hand(np.array([0.12, 0.0, 0.35]), np.array([-0.12, 0.1, 0.3]))
    hand = HandPose(INTRINSICS.project(kp), kp, "right")
    res = locate_target(hand, obs)
    g = Grasp(t=res.point, R=np.eye(3), width=0.05, score=0.7)
    rec = GraspRecorder(tmp_path / "run.rrd")
    rec.observation(obs)
    rec.pointing(hand, res, obs)
    rec.retrieval([RetrievedView("abc", 0.9, np.zeros((32, 32, 3), np.uint8), np.array([[3.0, 4.0]]), "mug")])
    rec.transfer(np.array([res.pixel]), res.roi_box, res.point)
    rec.rotation(hand, np.eye(3), res.point)
    rec.candidates([g, Grasp(t=res.point + 0.01, R=np.eye(3), width=0.04, score=0.2)])
    rec.chosen(g, "**chosen**")
    path = rec.close()
    got = _entities(path)
    for entity in ("/scene/camera/image", "/scene/camera/depth", "/scene/points", "/scene/pointing/ray",
                   "/scene/pointing/target", "/scene/pointing/hand", "/scene/camera/image/roi", "/roi/image",
                   "/retrieval/0/image", "/retrieval/0/image/contacts", "/scene/camera/image/transferred",
                   "/scene/grasp/R_h", "/scene/grasp/candidates", "/scene/grasp/chosen", "/summary"):
        assert entity in got, (entity, sorted(got))


def test_gripper_strips_span_the_width():
    g = Grasp(t=np.zeros(3), R=np.eye(3), width=0.08, depth=0.02)
    fingers = gripper_strips(g)[0]
    assert np.allclose(fingers[0], [0.02, 0.04, 0.0]) and np.allclose(fingers[-1], [0.02, -0.04, 0.0])
