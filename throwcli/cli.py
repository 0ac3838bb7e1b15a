"""Command-line entry point: ``throwcli detect | predict | evaluate | bench | report | simulate | triangulate``.

The commands live in :mod:`throwcli.commands`; this module only assembles them.
"""

from __future__ import annotations

from throwcli.cli_base import app
from throwcli.commands import bench as _bench  # noqa: F401  (registers commands)
from throwcli.commands import detect as _detect  # noqa: F401
from throwcli.commands import predict as _predict  # noqa: F401
from throwcli.commands import simulate as _simulate  # noqa: F401


def main() -> None:
    app()


if __name__ == "__main__":
    main()
