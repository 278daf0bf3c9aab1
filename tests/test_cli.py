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
