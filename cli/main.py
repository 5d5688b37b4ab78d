"""``finger``: the command-line interface (a click group of lazily loaded commands).

Each subcommand lives in its own module under ``cli/`` and is imported only
when it runs, so ``finger --help`` stays fast (no numba, no model import) and a
command whose module is missing does not break the others.

Errors become one line on stderr and an exit code, with the traceback only
under ``--debug``:

=====  ==========================================================
code   meaning
=====  ==========================================================
0      success
1      an I/O error (disk full, permission), or a bug: rerun with --debug
2      invalid input: config file, command-line value, output folder
3      numerical failure of the model (Newton did not converge)
130    interrupted (Ctrl-C, SIGINT); no partial file is left behind
143    terminated (SIGTERM); likewise
129    hung up (SIGHUP); likewise
=====  ==========================================================
"""
from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import sys
import traceback

import click

from cli.options import DEFAULT_OUT, OutFolder, Settings
from cli.signals import ending_signals, interrupt_exit_code, interruption

# In finger's own process only: Arrow's buffers come from the system allocator, whose
# freed memory ``core.report.build.release_free_memory`` hands back (mimalloc, Arrow's
# default, keeps it), which lowers the report's peak memory. A user's own setting is kept.
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")

#: Subcommands: name -> (module exposing ``command``, one-line help shown by ``finger --help``).
COMMANDS = {
    "sweep": ("cli.sweep", "Run the rho0 sweep of a config (KSM or QSM); write Parquet + MCAP."),
    "error-study": ("cli.error_study", "QSM against the exact KSM for several steps (Fig. 6)."),
    "check": ("cli.check", "Validate a config and print its geometry diagnostics."),
    "report": ("cli.report", "Reproduce the paper's figures and tables as an HTML report."),
    "design-map": ("cli.design_map", "Sweep a grid of designs (on Dask) and map their grasp."),
    "export": ("cli.export", "Export a linkage config to another engine (mjcf: MuJoCo)."),
    "validate": ("cli.validate", "Check a linkage config's KSM against MuJoCo's statics."),
}

EXIT_INTERNAL, EXIT_INPUT, EXIT_MODEL, EXIT_INTERRUPTED = 1, 2, 3, 130
KERNEL_MODES = ("auto", "compiled", "python")  # = core.model.jit.MODES (not imported: --help stays fast)
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())  # click >= 8.2


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


class LazyGroup(click.Group):
    """A group whose commands are imported on first use (``COMMANDS``)."""

    def list_commands(self, ctx):
        lazy = [name for name, (module, _) in COMMANDS.items() if _available(module)]
        return sorted(set(super().list_commands(ctx)) | set(lazy))

    def get_command(self, ctx, name):
        if name in self.commands:
            return self.commands[name]
        if name not in COMMANDS:
            return None
        module_name = COMMANDS[name][0]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                return None  # that command is not installed (yet)
            raise
        return module.command

    def format_commands(self, ctx, formatter):
        """List the commands from ``COMMANDS`` without importing them."""
        rows = []
        for name in self.list_commands(ctx):
            if name in COMMANDS:
                rows.append((name, COMMANDS[name][1]))
            else:
                rows.append((name, self.commands[name].get_short_help_str(80)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


class FingerGroup(LazyGroup):
    """``LazyGroup`` that turns the core's exceptions into one-line errors and exit codes."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except KeyboardInterrupt as exc:  # SIGINT, and SIGTERM / SIGHUP (cli.signals)
            _fail(ctx, f"{interruption(exc)}; files of this run were not written",
                  interrupt_exit_code(exc))
        except MemoryError:
            _fail(ctx, "not enough memory for this input; nothing was written", EXIT_INPUT)
        except RecursionError:
            _fail(ctx, "the input is nested too deeply to process; nothing was written",
                  EXIT_INPUT)
        except Exception as exc:  # noqa: BLE001: every error ends as one line
            _fail(ctx, str(exc) or type(exc).__name__, exit_code(exc))

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        """As click's, but usage errors are one line too (``error: ... (see --help)``)."""
        with ending_signals():
            return self._main(args, prog_name, complete_var, standalone_mode, **extra)

    def _main(self, args, prog_name, complete_var, standalone_mode, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _NO_ARGS_IS_HELP as exc:  # bare `finger`: the help, as click shows it
            exc.show()
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if getattr(exc, "ctx", None) else ""
            click.echo(f"error: {_one_line(exc.format_message())}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("error: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(code if isinstance(code, int) else 0)


def exit_code(exc: BaseException) -> int:
    """The exit code of an exception raised by a command (see the module docstring).

    Modules are looked up in ``sys.modules`` only: an exception of a module
    that was never imported cannot be raised.
    """
    def cls(module: str, name: str):
        return getattr(sys.modules.get(module), name, None)

    invalid = [cls("core.config", "ConfigError"), cls("core.config", "QuantityError"),
               cls("core.output", "OutputError"), cls("core.study_plan", "StudyInputError")]
    model = [cls("core.model.errors", "ModelError")]
    if any(c is not None and isinstance(exc, c) for c in invalid):
        return EXIT_INPUT
    if any(c is not None and isinstance(exc, c) for c in model):
        return EXIT_MODEL
    return EXIT_INTERNAL


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fail(ctx: click.Context, message: str, code: int) -> None:
    debug = ctx.find_object(Settings).debug if ctx.find_object(Settings) else False
    if debug:
        traceback.print_exc()
    exc = sys.exc_info()[1]
    bug = code == EXIT_INTERNAL and not isinstance(exc, OSError)
    prefix = "internal error: " if bug else ""
    hint = " (rerun with --debug for the traceback)" if bug and not debug else ""
    click.echo(f"error: {prefix}{_one_line(message)}{hint}", err=True)
    ctx.exit(code)


@click.group(cls=FingerGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More messages (repeat for debug logging).")
@click.option("-q", "--quiet", is_flag=True, help="No messages and no progress bar; errors only.")
@click.option("--debug", is_flag=True, help="Show the traceback of an error.")
@click.option("-o", "--out", type=OutFolder(), default=None, metavar="DIR",
              help=f"Output folder of every command (default: {DEFAULT_OUT}/; "
                   "a command's own -o wins).")
@click.option("--overwrite", is_flag=True, help="Let commands replace files of an earlier run.")
@click.option("--kernels", type=click.Choice(KERNEL_MODES), default=None,
              help="Model kernels: compiled (numba, cached), python (the same code uncompiled: "
                   "no compilation, slower per point) or auto (default; python for small runs). "
                   "Same as FINGER_KERNELS.")
@click.version_option(package_name="finger", prog_name="finger")
@click.pass_context
def main(ctx, verbose, quiet, debug, out, overwrite, kernels):
    """Quasi-static modelling of a 2-DOF compliant underactuated finger
    (Quennouelle & Gosselin 2011): sweeps, QSM error studies, checks and the
    paper's report.

    Quantities accept units (20um, 0.02 mm); a bare number is in the unit the
    option states. Exit codes: 0 ok, 2 invalid input, 3 numerical failure,
    130 interrupted (143 SIGTERM, 129 SIGHUP).
    """
    from core import numba_cache

    if kernels is not None:
        os.environ["FINGER_KERNELS"] = kernels  # read by core.model.jit; children inherit it
    verbosity = -1 if quiet else verbose
    if numba_cache.NOTE and verbosity >= 1:
        click.echo(numba_cache.NOTE, err=True)
    ctx.obj = Settings(verbosity=verbosity, debug=debug, out=out, overwrite=overwrite)
    level = logging.WARNING if verbosity <= 0 else (logging.INFO if verbosity == 1 else logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


if __name__ == "__main__":  # python -m cli.main
    main()
