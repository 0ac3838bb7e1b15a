"""Placeholder until the bench command is built."""

from throwcli.cli_base import app, fail


@app.command("bench")
def _bench() -> None:
    """Not built yet."""
    raise fail("throwcli bench is not built yet", 1)
