"""Placeholder until the detect command is built."""

from throwcli.cli_base import app, fail


@app.command("detect")
def _detect() -> None:
    """Not built yet."""
    raise fail("throwcli detect is not built yet", 1)
