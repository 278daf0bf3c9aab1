import subprocess
import sys

from membank import __version__


def _membank(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_version():
    out = _membank("--version")
    assert out.returncode == 0
    assert out.stdout.strip() == f"membank {__version__}"


def test_help_lists_usage():
    out = _membank("--help")
    assert out.returncode == 0
    assert "Usage: membank" in out.stdout


def test_transfer_radius_option_parses_metres_or_none():
    import pytest
    import typer

    from pipeline.cli.options import transfer_radius_overrides

    assert transfer_radius_overrides(None) == {}
    assert transfer_radius_overrides("None") == {"transfer_radius": None}
    assert transfer_radius_overrides("0.035") == {"transfer_radius": 0.035}
    for bad in ("0", "-0.02", "inf", "nan", "2cm"):
        with pytest.raises(typer.BadParameter, match="positive radius"):
            transfer_radius_overrides(bad)
