"""The ``throwcli`` command: one Typer app, each verb registered from its own module.

``throwcli detect | triangulate | predict | evaluate | bench | report | simulate``. Each
command module holds one command function (parse, call the library, print a summary);
this module only names them.
"""

from __future__ import annotations

import typer

from throwcli import __version__
from throwcli.cli.bench import bench_cmd
from throwcli.cli.detect import detect_cmd
from throwcli.cli.evaluate import evaluate_cmd
from throwcli.cli.predict import predict_cmd
from throwcli.cli.report import report_cmd
from throwcli.cli.simulate import simulate_cmd
from throwcli.cli.triangulate import triangulate_cmd

app = typer.Typer(
    name="throwcli",
    help="Find a thrown ball in recorded stereo flights, locate it in 3D and predict the rest of its flight.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# the order in which --help lists them: the data path first
for _name, _fn in (
    ("detect", detect_cmd),
    ("triangulate", triangulate_cmd),
    ("predict", predict_cmd),
    ("evaluate", evaluate_cmd),
    ("bench", bench_cmd),
    ("report", report_cmd),
    ("simulate", simulate_cmd),
):
    app.command(_name)(_fn)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"throwcli {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version and exit."),
) -> None:
    """throwcli: detection, stereo localisation and k-NN prediction of thrown balls."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
