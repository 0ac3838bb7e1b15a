"""Exceptions that map onto the contract's exit codes.

0 done; 2 wrong usage (bad option values); 3 invalid input data; 1 internal error.
Messages are one line that names the file, the row or frame, and the problem.
"""

from __future__ import annotations

from pathlib import Path


class ThrowcliError(Exception):
    """Base class: an error the CLI reports as one line with a known exit code."""

    exit_code = 1


class UsageError(ThrowcliError):
    """A bad option value or combination (exit 2)."""

    exit_code = 2


class ParameterError(ValueError):
    """A parameter of a public function is out of range or not one of its choices.

    Stages and library functions raise it (a ``ValueError``, as any Python caller expects);
    the message names the function's parameter, never a command-line flag. The CLI maps
    :attr:`param` to its flag and reports a usage error (exit 2).

    Parameters
    ----------
    param : str
        The parameter's name, e.g. ``"k"`` or ``"out_of_range_pct"``.
    problem : str
        What is wrong with it, e.g. ``"must be >= 1; got 0"``.
    """

    def __init__(self, param: str, problem: str):
        self.param = param
        self.problem = problem
        super().__init__(f"{param} {problem}")


class InputError(ThrowcliError):
    """Invalid input data (exit 3).

    Parameters
    ----------
    path : path-like or None
        The file (or folder) at fault.
    problem : str
        What is wrong, in a few words.
    where : str, optional
        The row, frame or key, e.g. ``"row 7"`` or ``"frame 12"``.
    """

    exit_code = 3

    def __init__(self, path: str | Path | None, problem: str, where: str | None = None):
        self.path = None if path is None else Path(path)
        self.problem = problem
        self.where = where
        parts = []
        if self.path is not None:
            parts.append(str(self.path))
        if where:
            parts.append(where)
        parts.append(problem)
        super().__init__(": ".join(parts))
