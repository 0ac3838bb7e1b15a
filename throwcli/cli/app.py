"""The ``throwcli`` command: one Typer app, each verb registered from its own module.

``throwcli detect | triangulate | predict | evaluate | bench | report | simulate``. Each
command module holds one command function (parse, call the library, print a summary);
this module names them, turns click's usage errors into one ``error:`` line (exit 2) and
handles SIGINT / SIGTERM from the first import on (:func:`throwcli.cli.base.install_signal_handlers`).
"""

from __future__ import annotations

import os
import signal
import sys


def _started_as_the_cli() -> bool:
    """Whether this process is the ``throwcli`` command itself (not a test importing the app,
    not a worker process that re-imports the main script)."""
    main_mod = sys.modules.get("__main__")
    spec = getattr(main_mod, "__spec__", None)
    named = (spec is not None and spec.name == "throwcli.__main__") or os.path.basename(getattr(main_mod, "__file__", None) or "") == "throwcli"
    mp = sys.modules.get("multiprocessing")
    return named and (mp is None or mp.current_process().name == "MainProcess")


def _interrupted_while_starting(signum, frame) -> None:
    # nothing is written before the command starts: say so and leave
    os.write(2, b"error: interrupted\n")
    os._exit(128 + signum)


# the imports below take most of a second; a signal meanwhile gets the same line and code
# as one during the work (main() installs the full handlers)
if _started_as_the_cli():
    for _sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(_sig) != signal.SIG_IGN:  # ignored by the parent (a background job): kept so
            signal.signal(_sig, _interrupted_while_starting)

import typer  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

from throwcli import __version__  # noqa: E402
from throwcli.cli.base import fail, install_signal_handlers  # noqa: E402
from throwcli.cli.bench import bench_cmd  # noqa: E402
from throwcli.cli.detect import detect_cmd  # noqa: E402
from throwcli.cli.evaluate import evaluate_cmd  # noqa: E402
from throwcli.cli.predict import predict_cmd  # noqa: E402
from throwcli.cli.report import report_cmd  # noqa: E402
from throwcli.cli.simulate import simulate_cmd  # noqa: E402
from throwcli.cli.triangulate import triangulate_cmd  # noqa: E402

try:  # typer vendors click from 0.2x on
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
except ImportError:  # pragma: no cover - typer with click as a dependency
    from click.exceptions import ClickException, NoArgsIsHelpError


class _Commands(TyperGroup):
    """The root group: usage errors as one ``error:`` line (exit 2) instead of click's boxed usage text.

    ``throwcli`` alone and ``--help`` still print the help; everything else click rejects
    while parsing (a missing argument, a bad number, an unknown option, a bad choice) is one
    line on stderr that names the option and points to the command's ``--help``.
    """

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0
        except NoArgsIsHelpError as exc:  # the help itself was printed while parsing
            code = exc.exit_code
        except ClickException as exc:
            ctx = getattr(exc, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            fail(" ".join(exc.format_message().split()) + hint, exc.exit_code)
            code = exc.exit_code
        except typer.Abort:  # end of input at a prompt (throwcli has none) or click's own abort
            fail("interrupted", 130)
            code = 130
        if standalone_mode:
            sys.exit(code)
        return code


app = typer.Typer(
    cls=_Commands,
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
    """The ``throwcli`` entry point: SIGINT and SIGTERM handled alike, then the app."""
    install_signal_handlers()
    app()


if __name__ == "__main__":
    main()
