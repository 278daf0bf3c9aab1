import sys
from pathlib import Path

import pytest

# importlib mode does not put test folders on sys.path; the scene helpers live next to the tests.
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def membank_app():
    """The ``membank`` typer app with the runtime's verbs, registered once however many tests use it."""
    from membank.cli import _register_plugins, app

    if not any(c.name == "grasp" for c in app.registered_commands):
        _register_plugins(app)
    return app
