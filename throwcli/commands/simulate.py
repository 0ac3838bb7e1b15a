"""Placeholder until the simulate command is built."""

from throwcli.cli_base import app, fail


@app.command("simulate")
def _simulate() -> None:
    """Not built yet."""
    raise fail("throwcli simulate is not built yet", 1)
