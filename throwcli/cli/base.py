"""What every command shares: consoles, error handling, option vocabularies, progress.

Diagnostics go to stderr; a :class:`~throwcli.errors.ThrowcliError` becomes one line and its
exit code, a :class:`~throwcli.errors.ParameterError` raised by a stage becomes a usage error
(exit 2) that names the command-line flag, anything else ``internal error`` and exit 1.
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Callable, TypeVar

import numpy as np
import typer
from rich.console import Console

from throwcli.errors import ParameterError, ThrowcliError, UsageError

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
        except ParameterError as exc:
            # a parameter the user set is a usage error; any other (an array a stage was
            # handed) is the program's own fault
            if exc.param in FLAGS:
                raise fail(f"{FLAGS[exc.param]} {exc.problem}", UsageError.exit_code) from None
            if os.environ.get("THROWCLI_DEBUG"):
                raise
            raise fail(f"internal error: {type(exc).__name__}: {exc}", 1) from None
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


def progress_enabled() -> bool:
    """Rich progress bars only on a terminal, so CI logs and pipes stay clean."""
    return sys.stderr.isatty()


#: Library parameter -> command-line flag, for usage errors raised by the stages
#: (:class:`~throwcli.errors.ParameterError` names the parameter, the user typed the flag).
FLAGS: dict[str, str] = {
    "k": "--k",
    "mode": "--mode",
    "out_of_range_pct": "--out-of-range",
    "min_observed": "--min-observed",
    "t_move": "--t-move",
    "catch_centre": "--catch-centre",
    "catch_radius": "--catch-radius",
    "fps": "--fps",
    "resample": "--resample",
    "trials": "--trials",
    "inlier_tol": "--inlier-tol",
    "seed": "--seed",
    "low": "--low",
    "high": "--high",
    "strategy": "--hough-strategy",
    "hough_strategy": "--hough-strategy",
    "draw": "--circle-draw",
    "circle_draw": "--circle-draw",
    "detector": "--detector",
    "backend": "--backend",
    "stereo_check": "--stereo-check",
    "background_mode": "--background-mode",
    "threshold_mode": "--thresholds",
    "light_profile": "--light-profile",
    "radius_range": "--radius-range",
    "radius_profile": "--radius-profile",
    "method": "--method",
    "repeat": "--repeat",
    "warmup": "--warmup",
    "sweep": "--sweep",
    "sweep_repeat": "--sweep-repeat",
    "sweep_stride": "--sweep-stride",
    "knn_large_n": "--knn-large-n",
    "cli_wall": "--cli-wall",
    "deadline_ms": "--deadline-ms",
    "workers": "--workers",
    "replays": "--replays",
    "flights": "FLIGHTS",
}




class progress:
    """A rich progress bar on a terminal (stderr), nothing otherwise.

    Used as ``with progress("detect") as bar: run(..., progress=bar)``: the object is the
    ``callback(done, total)`` every long-running library function takes.
    """

    def __init__(self, label: str, total: int | None = None, staged: bool = False):
        self.label = label
        self.total = total
        self.staged_only = staged
        self.bar = None
        self.task = None
        self._stages: dict[str, int] = {}

    def __enter__(self) -> "progress":
        if progress_enabled():
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                console=err_console, transient=True,
            )
            self.bar.__enter__()
            if not self.staged_only:
                self.task = self.bar.add_task(self.label, total=self.total)
        return self

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=total)

    def staged(self, stage: str, done: int, total: int) -> None:
        """The ``callback(stage, done, total)`` of work in several stages: one bar per stage."""
        if self.bar is None:
            return
        if stage not in self._stages:
            self._stages[stage] = self.bar.add_task(stage, total=total)
        self.bar.update(self._stages[stage], completed=done, total=total)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


def note(message: str) -> None:
    """One diagnostic line on stderr, never wrapped or marked up."""
    err_console.print(message, soft_wrap=True, markup=False, highlight=False)


def say(text: str) -> None:
    """One summary line, never wrapped (logs and pipes keep whole lines)."""
    console.print(text, soft_wrap=True)


def parse_triple(text: str | None, option: str) -> tuple[float, float, float] | None:
    """``"0.25,0,1.2"`` -> (0.25, 0.0, 1.2); None stays None."""
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise UsageError(f"{option} needs X,Y,Z numbers; got '{text}'") from None
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise UsageError(f"{option} needs three finite numbers X,Y,Z; got '{text}'")
    return vals  # type: ignore[return-value]


def parse_range(text: str | None, option: str) -> tuple[float, float] | None:
    """``"10:70"`` -> (10.0, 70.0)."""
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise UsageError(f"{option} must look like MIN:MAX, got '{text}'") from None
    if not (np.isfinite(a) and np.isfinite(b)) or a <= 0 or b < a:
        raise UsageError(f"{option} must satisfy 0 < MIN <= MAX, got '{text}'")
    return (a, b)


def parse_profile(text: str | None, option: str) -> list[tuple[int, int, float, float]]:
    """``"0-30:15:40,31-90:20:60"`` -> [(0, 30, 15, 40), (31, 90, 20, 60)]."""
    if not text:
        return []
    out = []
    for part in text.split(","):
        try:
            frames, a, b = part.split(":")
            first, last = (int(v) for v in frames.split("-"))
            a_f, b_f = float(a), float(b)
        except ValueError:
            raise UsageError(f"{option} entries must look like FIRST-LAST:A:B, got '{part}'") from None
        if last < first or a_f < 0 or b_f < a_f:
            raise UsageError(f"{option} entry '{part}' is not ordered (FIRST <= LAST, 0 <= A <= B)")
        out.append((first, last, a_f, b_f))
    return out
