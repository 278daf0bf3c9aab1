"""Episodes end to end on the simulated SR3: deterministic for a seed, scored, recorded."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from pipeline.eval import METHODS  # noqa: E402
from pipeline.sim.episode import Runtime, prepare_episode, run_methods  # noqa: E402
from pipeline.sim.episode_record import OUTCOMES  # noqa: E402
from pipeline.sim.tasks import load_tasks  # noqa: E402


def _run(bank, method, task="mug.handle", scene="single", seed=2):
    prep = prepare_episode(load_tasks()[task], scene, seed)
    try:
        return prep, run_methods(prep, [METHODS[method]], Runtime(bank))[0]
    finally:
        prep.close()


def test_random_point_episode_is_deterministic_and_scored(tiny_bank):
    prep_a, a = _run(tiny_bank, "random_point")
    prep_b, b = _run(tiny_bank, "random_point")
    assert np.array_equal(prep_a.observation.color, prep_b.observation.color)
    assert np.array_equal(prep_a.pointing.keypoints_3d, prep_b.pointing.keypoints_3d)
    ja, jb = a.to_json(), b.to_json()
    ja.pop("timings"), jb.pop("timings")
    assert ja == jb
    assert a.outcome in OUTCOMES and a.point is not None
    assert a.success == (a.outcome == "success")
    assert a.success <= (a.lifted and a.part_contact)


def test_episode_cli_writes_a_readable_rrd(tiny_bank, tmp_path):
    from rerun.chunk import RrdReader
    from typer.testing import CliRunner

    from membank.cli import _register_plugins, app

    _register_plugins(app)
    rrd = tmp_path / "ep.rrd"
    result = CliRunner().invoke(app, ["episode", "--bank", str(tiny_bank), "--task", "hammer.handle",
                                      "--scene", "single", "--seed", "0", "--method", "random_point",
                                      "--rrd", str(rrd), "--json"])
    assert result.exit_code == 0, result.output
    assert '"method": "random_point"' in result.output
    paths = {c.entity_path.lstrip("/") for c in RrdReader(str(rrd)).stream()}
    assert {"scene/camera/image", "summary", "episode/after"} <= paths
    bad = CliRunner().invoke(app, ["episode", "--bank", str(tiny_bank), "--task", "nope.part"])
    assert bad.exit_code == 2 and "unknown task" in bad.output
