"""rerun's script flags on the membank verbs: the same names and help as ``rr.script_add_args``, and a
``--save`` file that rerun reads back with its default blueprint."""

import argparse

import numpy as np
import pytest
import rerun as rr
import typer
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from membank import rerun_cli
from membank.cli import app
from membank.testing import make_bank, make_row

runner = CliRunner()


def test_flags_have_rerun_s_names_and_help():
    parser = argparse.ArgumentParser()
    rr.script_add_args(parser)
    theirs = {a.dest: (a.nargs != 0, a.help) for a in parser._actions if a.option_strings and a.dest != "help"}
    # --headless is the default here (a verb never spawns a viewer unasked), so --spawn stands in for it
    assert set(theirs) == {*rerun_cli.RERUN_FLAGS, "headless"}
    assert {name: theirs[name] for name in rerun_cli.RERUN_FLAGS} == rerun_cli.RERUN_FLAGS


def test_view_save_writes_a_recording_rerun_reads_back(tmp_path):
    rng = np.random.default_rng(3)
    bank = make_bank(tmp_path / "bank", [make_row(rng, i, category=i % 3) for i in range(4)])
    out = tmp_path / "out.rrd"
    result = runner.invoke(app, ["view", str(bank.root), "--save", str(out)])
    assert result.exit_code == 0, result.output
    reader = RrdReader(str(out))
    assert reader.recordings() and reader.blueprints()  # the data and the default layout
    paths = {c.entity_path.lstrip("/") for c in reader.stream()}
    assert {"crop/image", "hand/canonical", "metadata"} <= paths


@pytest.mark.parametrize(("args", "message"), [(["--save", "x.rrd", "--spawn"], "choose one of --save, --spawn"),
                                               (["--url", "rerun+http://localhost:9876/proxy"], "--url needs")])
def test_conflicting_flags_are_usage_errors(tmp_path, args, message):
    result = runner.invoke(app, ["view", str(tmp_path), *args])
    assert result.exit_code == 2 and message in result.output


def test_rrd_is_an_alias_of_save():
    assert rerun_cli.with_rrd(None, "a.rrd") == rerun_cli.save_to("a.rrd")
    assert rerun_cli.with_rrd(None, None) is None
    with pytest.raises(typer.Exit):
        rerun_cli.with_rrd(rerun_cli.namespace(spawn=True), "a.rrd")
    assert rerun_cli.namespace(spawn=True).headless is False and rerun_cli.save_to("a.rrd").headless is True
