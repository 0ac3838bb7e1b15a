"""The Typer app object and the error handling every command shares.

Command modules in :mod:`throwcli.commands` register on :data:`app`; :mod:`throwcli.cli`
imports them all. Diagnostics go to stderr; a :class:`~throwcli.errors.ThrowcliError`
becomes one line and its exit code, anything else ``internal error`` and exit 1.
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Callable, TypeVar

import typer
from rich.console import Console

from throwcli import __version__
from throwcli.errors import ThrowcliError, UsageError

app = typer.Typer(
    name="throwcli",
    help="Find a thrown ball in recorded stereo flights, locate it in 3D and predict the rest of its flight.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
#: Summaries and tables.
console = Console()
#: Diagnostics, warnings and errors.
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable)


def fail(message: str, code: int) -> "typer.Exit":
    """Print one error line to stderr and return the Exit to raise."""
    # soft_wrap keeps the message on one line whatever the terminal width
    err_console.print(f"error: {message}", soft_wrap=True, highlight=False, markup=False)
    return typer.Exit(code)


def guarded(fn: F) -> F:
    """Turn throwcli errors into one stderr line and the contract's exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort):
            raise
        except ThrowcliError as exc:
            raise fail(str(exc), exc.exit_code) from None
        except KeyboardInterrupt:
            raise fail("interrupted", 130) from None
        except Exception as exc:  # an internal error: one line, exit 1; THROWCLI_DEBUG=1 re-raises
            if os.environ.get("THROWCLI_DEBUG"):
                raise
            raise fail(f"internal error: {type(exc).__name__}: {exc}", 1) from None

    return wrapper  # type: ignore[return-value]


def choice(value: str, allowed: tuple[str, ...], option: str) -> str:
    """Validate an option against allowed words (exit 2 on a bad value)."""
    v = value.strip().lower()
    if v not in allowed:
        raise UsageError(f"{option} must be one of {', '.join(allowed)}; got '{value}'")
    return v


def _version(value: bool) -> None:
    if value:
        typer.echo(f"throwcli {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version and exit."),
) -> None:
    """throwcli: detection, stereo localisation and k-NN prediction of thrown balls."""


def progress_enabled() -> bool:
    """Rich progress bars only on a terminal, so CI logs and pipes stay clean."""
    return sys.stderr.isatty()
