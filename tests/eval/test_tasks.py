"""The task table: rows valid against the synthetic world, orientations as the words say."""

import numpy as np
import pytest

from pipeline.eval.tasks import TASKS_CSV, Task, intended_rotation, load_tasks
from pipeline.sim import catalog, hand_model


def test_table_loads_and_matches_the_world():
    tasks = load_tasks()
    assert "mug.handle" in tasks and tasks["mug.handle"].part == "handle"
    assert {t.split for t in tasks.values()} == {"seen", "unseen"}
    for t in tasks.values():
        info = catalog.category(t.category)
        info.part(t.part)  # raises when the part does not exist
        assert info.split == t.split, t.name
        hand_model.grasp_type(t.grasp_type)


def test_bad_rows_name_file_and_line(tmp_path):
    bad = tmp_path / "tasks.csv"
    bad.write_text(TASKS_CSV.read_text().splitlines()[0] + "\nx.y,x,y,power,sideways,across,seen,do it\n")
    with pytest.raises(ValueError, match=r"tasks.csv:2.*approach"):
        load_tasks(bad)


def test_intended_rotations():
    tasks = load_tasks()
    # A bar along base y at x = 0.45: top-down, closing across the bar = ±x.
    bar = np.array([[0.45, y, 0.02] for y in np.linspace(-0.1, 0.1, 9)]) + [[0.003, 0, 0]] * 9
    R = intended_rotation(tasks["hammer.handle"], bar)
    assert np.allclose(R[:, 0], [0, 0, -1]) and abs(R[0, 1]) == pytest.approx(1.0)
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    # Side approach from the base at the origin towards a body at (0.4, 0.3).
    body = np.array([[0.4, 0.3, z] for z in (0.0, 0.1)])
    side = Task("mug.body", "mug", "body", "power", "side", "horizontal", "seen", "grab the mug")
    R = intended_rotation(side, body)
    assert np.allclose(R[:, 0], [0.8, 0.6, 0]) and np.allclose(R[:, 1], [-0.6, 0.8, 0])
    # Rim pinch: closing from the object's axis towards the target.
    R = intended_rotation(tasks["bowl.rim"], body, target_base=[0.5, 0.3, 0.05], object_axis_base=[0.4, 0.3, 0.0])
    assert np.allclose(R[:, 1], [1, 0, 0])
    with pytest.raises(ValueError, match="radial"):
        intended_rotation(tasks["bowl.rim"], body)
