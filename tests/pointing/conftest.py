import pytest


@pytest.fixture(scope="session")
def membank_app():
    """The ``membank`` typer app with the runtime's verbs, registered once however many tests use it."""
    from membank.cli import _register_plugins, app

    if not any(c.name == "grasp" for c in app.registered_commands):
        _register_plugins(app)
    return app
