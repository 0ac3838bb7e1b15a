"""The ``throwcli`` command: one Typer app, each verb registered from its own module.

``throwcli detect | triangulate | predict | evaluate | bench | report | simulate``. Each
command module holds one command function (parse, call the library, print a summary);
this module names them, turns click's usage errors into one ``error:`` line (exit 2) and
handles SIGINT / SIGTERM from the first import on (:func:`throwcli.cli.base.install_signal_handlers`).
"""

from __future__ import annotations

import gc
import os
import re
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


def batch_uses_workers(argv: list[str]) -> bool:
    """Whether ``argv`` (without the program) is a ``batch`` that will start local worker processes.

    True for ``[root options] batch ...`` without ``--dask``/``--scheduler``, ``--jobs 1``
    or ``-h``/``--help``, and with ``--jobs`` above 1 or more than one core to use by
    default. A guess from the words alone: wrong only in costing (or saving) the early start
    of the workers' server (:func:`throwcli.batch.pool.start_server`), never in what runs.
    """
    i = 0
    while i < len(argv) and argv[i].startswith("-"):
        i += 2 if argv[i] == "--threads" else 1  # the root's only option with a value
    if i >= len(argv) or argv[i] != "batch":
        return False
    rest = argv[i + 1:]
    if any(a in ("-h", "--help", "--dask", "--scheduler") or a.startswith(("--dask=", "--scheduler=")) for a in rest):
        return False
    for j, a in enumerate(rest):
        value = a.split("=", 1)[1] if a.startswith("--jobs=") else (rest[j + 1] if a == "--jobs" and j + 1 < len(rest) else None)
        if value is not None:
            return value.strip() not in ("0", "1") and value.strip().isdigit()
    try:
        return len(os.sched_getaffinity(0)) > 1
    except (AttributeError, OSError):
        return (os.cpu_count() or 1) > 1


class _NoCollectionWhileImporting:
    """``builtins.__import__`` with Python's cyclic garbage collector paused while a module loads.

    A command's start-up imports about 1,200 modules, which build a million long-lived objects
    (functions, classes, dicts) and no garbage: the collector, triggered every 700 new
    objects, scans them again and again for nothing (about a fifth of a warm ``throwcli
    detect``). So the collector pauses while an import statement runs; when one that loaded
    new modules ends, what exists then is frozen (:func:`gc.freeze`: never scanned again; it
    is the modules' state, which lives as long as the process) and the collector runs again
    as usual for the command's own work. The command itself is unchanged.
    """

    def __init__(self, real_import):
        import _thread

        self.real = real_import
        self.depth = 0
        self.modules = len(sys.modules)
        self.thread = _thread.get_ident  # only the thread that installed it pauses the collector
        self.owner = _thread.get_ident()

    def __call__(self, name, globals=None, locals=None, fromlist=(), level=0):
        if (self.depth == 0 and not gc.isenabled()) or self.thread() != self.owner:
            # paused by someone else (theirs to resume), or another thread's import
            return self.real(name, globals, locals, fromlist, level)
        if self.depth == 0:
            gc.disable()
        self.depth += 1
        try:
            return self.real(name, globals, locals, fromlist, level)
        finally:
            self.depth -= 1
            if self.depth == 0:
                if len(sys.modules) != self.modules:
                    self.modules = len(sys.modules)
                    gc.freeze()
                gc.enable()


def pause_collection_while_importing() -> None:
    """Install :class:`_NoCollectionWhileImporting` (once; the ``throwcli`` command does, at its start)."""
    import builtins

    if not isinstance(builtins.__import__, _NoCollectionWhileImporting):
        builtins.__import__ = _NoCollectionWhileImporting(builtins.__import__)


# the imports below take most of a second; a signal meanwhile gets the same line and code
# as one during the work (main() installs the full handlers)
if _started_as_the_cli():
    pause_collection_while_importing()
    for _sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(_sig) != signal.SIG_IGN:  # ignored by the parent (a background job): kept so
            signal.signal(_sig, _interrupted_while_starting)
    if batch_uses_workers(sys.argv[1:]):
        # the workers' server imports (the longest part of a batch's start-up) while this
        # process imports the CLI and checks the inputs
        from throwcli.batch.pool import start_server

        start_server()

import typer  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

#: The plain values an option takes without a validation library: a whole number, a decimal
#: number (no exponent), as the two would parse them; anything else goes to Typer's own coercion.
_PLAIN_INT = re.compile(r"-?(?:0|[1-9][0-9]{0,17})")
_PLAIN_FLOAT = re.compile(r"-?(?:0|[1-9][0-9]{0,17})(?:\.[0-9]{1,17})?")


class _PlainCoercion:
    """Typer's coercion of one parameter, with the common plain values taken without Pydantic.

    Typer (from 0.2x) checks every option's value with a Pydantic ``TypeAdapter``: importing
    Pydantic and building an adapter per option costs a warm ``throwcli detect`` about a tenth
    of its start-up, for values like ``--out results`` or ``--trials 512``. This takes a value
    itself only where the result cannot differ from Pydantic's: a string or a bool as it is; an
    int or float (or a whole or decimal number without exponent, plus sign, spaces or leading
    zeros) as Python reads it, which is what Pydantic returns for those; a path string as ``Path``,
    then Typer's own checks (exists, readable, ...); a choice through Typer's own matching.
    Every other value, and every error, goes to the parameter's own coercion, built when
    first needed, so messages and edge cases are Typer's and Pydantic's as before.
    """

    def __init__(self, descriptor, build):
        from pathlib import Path

        self.descriptor = descriptor
        self.annotation = descriptor.annotation
        self.parameter_info = descriptor.parameter_info
        self._build = build
        self._full = None
        self._path = Path

    def full(self):
        """The parameter's own coercion (Typer's, with Pydantic)."""
        if self._full is None:
            self._full = self._build(self.descriptor)
        return self._full

    def coerce(self, value, param, ctx):
        multi = param.multiple or param.nargs == -1
        if value is None and not multi:
            return None
        if not multi:
            try:
                got = self._plain(value, param, ctx)
            except Exception:  # noqa: BLE001 - anything unusual: the parameter's own coercion decides
                got = _PlainCoercion
            if got is not _PlainCoercion:
                return got
        return self.full().coerce(value, param=param, ctx=ctx)

    def _plain(self, value, param, ctx):
        kind, info = self.annotation, self.parameter_info
        if kind is str:
            return value if isinstance(value, str) else _PlainCoercion
        if kind is bool:
            return value if isinstance(value, bool) else _PlainCoercion
        if kind is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            return int(value) if isinstance(value, str) and value.isascii() and _PLAIN_INT.fullmatch(value) else _PlainCoercion
        if kind is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return float(value)
            return float(value) if isinstance(value, str) and value.isascii() and _PLAIN_FLOAT.fullmatch(value) else _PlainCoercion
        if kind is self._path:
            from typer._param_types import coerce_cli_path

            if isinstance(value, str) and value and "\0" not in value:
                value = self._path(value)
            if not isinstance(value, self._path):
                return _PlainCoercion
            return coerce_cli_path(value, info, path_type=self._path, param=param, ctx=ctx)
        choices = self.descriptor.choices
        if choices is not None and isinstance(value, str):
            from typer._param_types import coerce_cli_choice

            try:
                return coerce_cli_choice(value, choices=choices, case_sensitive=self.descriptor.case_sensitive, ctx=ctx)
            except ValueError:  # not one of them: the message is Typer's
                return _PlainCoercion
        return _PlainCoercion

    @staticmethod
    def handles(descriptor, path_type) -> bool:
        """Whether a parameter of this type can take the plain path (no parser, file, range or list)."""
        info = descriptor.parameter_info
        if descriptor.file_annotation is not None or getattr(info, "parser", None) is not None:
            return False
        kind = descriptor.annotation
        if kind in (int, float):
            return info.min is None and info.max is None
        if kind is path_type:
            return getattr(info, "path_type", None) in (None, path_type)
        return kind in (str, bool) or (not descriptor.is_list and not descriptor.is_tuple and descriptor.choices is not None
                               and all(isinstance(c, str) for c in descriptor.choices))


def plain_coercion() -> bool:
    """Put :class:`_PlainCoercion` in front of Typer's per-parameter coercion, where this Typer has one; whether it did."""
    from pathlib import Path

    try:
        import typer.core as core
        from typer import _param_types  # the helpers the plain path calls

        build = core.build_runtime_param
        if getattr(build, "_throwcli_plain", False):
            return True
        if not (hasattr(_param_types, "coerce_cli_path") and hasattr(_param_types, "coerce_cli_choice")):
            return False
    except (ImportError, AttributeError):  # another Typer: its own coercion throughout
        return False

    def build_runtime_param(descriptor):
        try:
            plain = _PlainCoercion.handles(descriptor, Path)
        except AttributeError:
            plain = False
        return _PlainCoercion(descriptor, build) if plain else build(descriptor)

    build_runtime_param._throwcli_plain = True
    build_runtime_param.typer_own = build
    core.build_runtime_param = build_runtime_param
    return True


plain_coercion()

from throwcli import __version__  # noqa: E402
from throwcli.cli.base import fail, install_signal_handlers, piped_width, quiet_option, threads_option, verbose_option  # noqa: E402

# Each command module is light to import (Typer, rich, numpy, the config's vocabularies):
# numba, pandas, scipy, matplotlib and cv2 are imported inside the command functions, so
# `throwcli --version` and `--help` start quickly (tests/test_cli_byo.py checks it).
from throwcli.cli.batch import batch_cmd  # noqa: E402
from throwcli.cli.bench import bench_cmd  # noqa: E402
from throwcli.cli.detect import detect_cmd  # noqa: E402
from throwcli.cli.evaluate import evaluate_cmd  # noqa: E402
from throwcli.cli.import_ import import_cmd  # noqa: E402
from throwcli.cli.predict import predict_cmd  # noqa: E402
from throwcli.cli.report import report_cmd  # noqa: E402
from throwcli.cli.simulate import simulate_cmd  # noqa: E402
from throwcli.cli.triangulate import triangulate_cmd  # noqa: E402

try:  # typer vendors click from 0.2x on
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
except ImportError:  # pragma: no cover - typer with click as a dependency
    from click.exceptions import ClickException, NoArgsIsHelpError

def _help_width() -> None:
    """Help on a pipe at :data:`throwcli.cli.base.PIPED_WIDTH` columns (rich would use 80 and cut cells with '…')."""
    import typer.rich_utils as ru

    if ru.MAX_WIDTH is None:
        ru.MAX_WIDTH = piped_width()


#: What ``batch --dask ADDRESS`` takes as a scheduler address rather than a flight path
_ADDRESS = re.compile(r"^(?:[a-z][a-z0-9+]*://\S+|[A-Za-z0-9_.-]+:\d{1,5})$")


def dask_address_argv(argv: list[str]) -> list[str]:
    """``batch ... --dask ADDRESS`` and ``--dask=ADDRESS`` (the contract's spelling) as
    ``--dask --scheduler ADDRESS``: Typer has no option with an optional value, and a plain
    ``--dask`` followed by a flight path must stay a flag, so only a token that looks like a
    scheduler address (``tcp://host:8786``, ``host:8786``) is taken as one.
    """
    if "batch" not in argv:
        return argv
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--dask="):
            out += ["--dask", "--scheduler", a.split("=", 1)[1]]
        elif a == "--dask" and i + 1 < len(argv) and _ADDRESS.match(argv[i + 1]):
            out += ["--dask", "--scheduler", argv[i + 1]]
            i += 1
        else:
            out.append(a)
        i += 1
    return out


class _Commands(TyperGroup):
    """The root group: usage errors as one ``error:`` line (exit 2) instead of click's boxed usage text.

    ``throwcli`` alone and ``--help`` still print the help; everything else click rejects
    while parsing (a missing argument, a bad number, an unknown option, a bad choice) is one
    line on stderr that names the option and points to the command's ``--help``.
    """

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        import sys

        argv = sys.argv[1:] if args is None else list(args)
        if not argv or "-h" in argv or "--help" in argv:  # rich's help machinery costs ~0.5 s to import
            _help_width()
        args = dask_address_argv(argv)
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
    epilog="Run 'throwcli COMMAND -h' for a command's options and examples. Exit codes: 0 done, 2 usage, "
           "3 invalid input data (one line naming the file, row or frame), 1 internal error, 130/143 interrupted.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _examples(*lines: str) -> str:
    """A command's epilog: its examples, one per line (rich joins lines of one paragraph)."""
    return "\n\n".join(["Examples:", *(f"  $ {ln}" for ln in lines)])


#: Each command, in the order --help lists them (the data path first), with its examples.
COMMANDS = (
    ("detect", detect_cmd, _examples(
        "throwcli detect flights/sample_plain --out results/plain --plots",
        "throwcli detect flights/sample_clutter --detector hough --thresholds auto -q",
        "throwcli detect myflight --dump-params detect.toml     # then: --params detect.toml")),
    ("triangulate", triangulate_cmd, _examples(
        "throwcli triangulate calibration.yaml pixels.csv --out points.csv",
        "cat pixels.csv | throwcli triangulate calibration.yaml - --out - > points.csv")),
    ("predict", predict_cmd, _examples(
        "throwcli predict results/plain/tracks.csv --out results/plain     # the bundled database",
        "throwcli predict flights/sample_plain --db my_db.csv --k 12 --fit-weights",
        "cut -d, -f2,10-12 results/plain/tracks.csv | throwcli predict - --fps 110 --out results/txyz")),
    ("evaluate", evaluate_cmd, _examples(
        "throwcli evaluate --max-queries 10 --out results/evaluation",
        "throwcli evaluate --db my_db.csv --flights flights/sample_plain flights/sample_clutter --tracks-dir results")),
    ("bench", bench_cmd, _examples(
        "throwcli bench flights/sample_plain --repeat 20 --out results/bench/plain",
        "throwcli bench flights/sample_plain --sweep db_size,out_of_range --sweep-repeat 2")),
    ("report", report_cmd, _examples(
        "throwcli report --bench-dir results/bench/plain --out docs/results.md")),
    ("simulate", simulate_cmd, _examples(
        "throwcli simulate sim --flights 2 --seed 7 --db-size 50",
        "throwcli detect sim/flight_000 --out results/sim")),
    ("batch", batch_cmd, _examples(
        "throwcli batch flights --out results/batch --jobs 2",
        "throwcli batch 'recordings/2024-*' --resume --plots",
        "throwcli batch --from-list flights.txt --scheduler tcp://head:8786")),
    ("import", import_cmd, _examples(
        "throwcli import session.mcap --out flights     # -> flights/session/",
        "throwcli import videos/ --out flights --calibration calibration.yaml --sync estimate")),
)
for _name, _fn, _epilog in COMMANDS:
    app.command(_name, epilog=_epilog)(_fn)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"throwcli {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "-V", "--version", callback=_version, is_eager=True, help="Show the version and exit."),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """throwcli: detection, stereo localisation and k-NN prediction of thrown balls."""


def main() -> None:
    """The ``throwcli`` entry point: SIGINT and SIGTERM handled alike, then the app."""
    install_signal_handlers()
    app()


if __name__ == "__main__":
    main()
