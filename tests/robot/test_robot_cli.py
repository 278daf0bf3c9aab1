import json

import numpy as np
import typer
from typer.testing import CliRunner

from pipeline.cli.robot import register
from pipeline.grasp import Grasp


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("noop")(lambda: None)  # a second command keeps `robot` a sub-group
    register(app)
    return app


def test_info_prints_the_reference_numbers():
    out = CliRunner().invoke(_app(), ["robot", "info"])
    assert out.exit_code == 0, out.output
    assert "[0.0, 0.136, 1.0175]" in out.output
    assert "-135 … 130" in out.output and "120 mm" in out.output


def test_rehearse_picks_a_box_on_the_simulated_controller():
    out = CliRunner().invoke(_app(), ["robot", "rehearse", "--robot", "sr3", "--controller", "sim"])
    assert out.exit_code == 0, out.output
    assert "outcome: success" in out.output
    assert "setPowerState(True)" in out.output and "MoveLCommand" in out.output


def test_execute_reads_a_grasp_json_and_refuses_an_unreachable_grasp(tmp_path):
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking straight down from 1 m
    T_base_cam[:3, 3] = [0.4, 0.0, 1.0]
    far = Grasp(t=[0.6, 0.0, 0.9], R=np.column_stack([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]), width=0.05)
    path = tmp_path / "grasp.json"
    path.write_text(json.dumps({"grasp": {"graspnet_array": far.to_graspnet_array().tolist(),
                                          "tool_pose": far.tool_pose().tolist(),
                                          "tool_pose_base": (T_base_cam @ far.tool_pose()).tolist()}}))
    out = CliRunner().invoke(_app(), ["robot", "execute", str(path), "--controller", "sim"])
    assert out.exit_code == 1, out.output
    assert "outcome: refused" in out.output and "workspace" in out.output
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    out = CliRunner().invoke(_app(), ["robot", "execute", str(bad), "--controller", "sim"])
    assert out.exit_code != 0 and "bad.json" in out.output


def test_execute_falls_back_on_the_decisions_other_candidates(tmp_path):
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking straight down from 1 m
    T_base_cam[:3, 3] = [0.4, 0.0, 1.0]
    down = np.column_stack([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    far, near = Grasp(t=[0.6, 0.0, 0.9], R=down, width=0.05), Grasp(t=[0.05, 0.0, 0.93], R=down, width=0.05)
    path = tmp_path / "grasp.json"
    path.write_text(json.dumps({"grasp": {"graspnet_array": far.to_graspnet_array().tolist(),
                                          "tool_pose": far.tool_pose().tolist(),
                                          "tool_pose_base": (T_base_cam @ far.tool_pose()).tolist()},
                                "alternatives": [near.to_graspnet_array().tolist()]}))
    out = CliRunner().invoke(_app(), ["robot", "execute", str(path), "--controller", "sim"])
    assert "candidate #2 of 2" in out.output, out.output
    assert "outcome: no_contact" in out.output  # planned and carried out; nothing stands there to hold
    out = CliRunner().invoke(_app(), ["robot", "execute", str(path), "--controller", "sim", "--no-alternatives"])
    assert out.exit_code == 1 and "outcome: refused" in out.output


def test_other_arms_are_refused():
    out = CliRunner().invoke(_app(), ["robot", "rehearse", "--robot", "ur5", "--controller", "sim"])
    assert out.exit_code != 0 and "only the Rokae SR3" in out.output
