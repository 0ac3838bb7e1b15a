"""Placeholder until the predict command is built."""

from throwcli.cli_base import app, fail


@app.command("predict")
def _predict() -> None:
    """Not built yet."""
    raise fail("throwcli predict is not built yet", 1)
