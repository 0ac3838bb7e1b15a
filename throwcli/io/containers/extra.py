"""The error of a reader whose optional package is missing (kept apart so that every reader,
and the calibration loader's Kalibr hook, can raise it without importing the others)."""

from __future__ import annotations

from throwcli.errors import ThrowcliError


class MissingExtra(ImportError, ThrowcliError):
    """A reader's optional package is not installed; ``extra`` names the pip extra (exit 2,
    like a usage error: the command cannot run as asked on this installation)."""

    exit_code = 2

    def __init__(self, extra: str, package: str):
        super().__init__(f"reading this needs the optional package {package!r}: pip install 'throwcli[{extra}]'")
        self.extra = extra
        self.package = package
