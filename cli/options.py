"""Options and helpers shared by the ``finger`` commands.

Every command reads the global settings (``-v/-q``, ``--debug``, ``-o``,
``--overwrite``) from ``Settings`` in the click context, prints through
``say`` (silent with ``-q``) and shows progress through ``progress_bar``
(silent with ``-q`` or when stderr is not a terminal).

Quantities on the command line accept units, parsed by
``core.config.parse_quantity``: ``20um``, ``0.02 mm``, ``2e-5 m``. A bare
number takes the option's documented default unit.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import click

DEFAULT_OUT = Path("outputs")


@dataclass
class Settings:
    """Global options of ``finger`` (set by the group in ``cli/main.py``)."""

    verbosity: int = 0  # -1 quiet, 0 normal, >= 1 verbose
    debug: bool = False
    out: Path | None = None
    overwrite: bool = False


def settings(ctx: click.Context | None = None) -> Settings:
    """The global settings of the running command (defaults outside ``finger``)."""
    ctx = ctx or click.get_current_context(silent=True)
    obj = ctx.find_object(Settings) if ctx else None
    return obj or Settings()


def say(message: str, *, level: int = 0) -> None:
    """Print ``message`` on stdout unless the verbosity is below ``level`` (-q hides level 0)."""
    if settings().verbosity >= level:
        click.echo(message)


# --- quantities --------------------------------------------------------------
class Quantity(click.ParamType):
    """A physical quantity with units, converted to SI (e.g. a length -> metres)."""

    name = "quantity"

    def __init__(self, dimension: str = "length", default_unit: str = "mm"):
        self.dimension, self.default_unit = dimension, default_unit

    def get_metavar(self, param, ctx=None) -> str:
        return self.dimension.upper().replace(" ", "_")

    def convert(self, value, param, ctx):
        if isinstance(value, float):
            return value
        from core.config import QuantityError, parse_quantity
        try:
            return parse_quantity(str(value).strip(), self.dimension, self.default_unit)
        except QuantityError as exc:
            self.fail(f"{value!r}: {exc}", param, ctx)


class QuantityList(Quantity):
    """A comma-separated list of quantities (``0.2mm,20um``), each converted to SI."""

    name = "quantities"

    def get_metavar(self, param, ctx=None) -> str:
        return f"{super().get_metavar(param, ctx)}[,...]"

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        items = [item for item in str(value).split(",") if item.strip()]
        if not items:
            self.fail(f"{value!r}: expected one or more comma-separated {self.dimension}s", param, ctx)
        return [Quantity.convert(self, item, param, ctx) for item in items]


class CommandStep(float):
    """A QSM step that is not a length: an angle [rad] or a torque [N*m], the step of a
    linkage whose actuator is commanded by an angle or a torque (``dimension`` says which)."""

    dimension: str

    def __new__(cls, value: float, dimension: str):
        step = super().__new__(cls, value)
        step.dimension = dimension
        return step


class StepList(QuantityList):
    """Comma-separated QSM steps: lengths (a bare number is in mm), or, with their units,
    angles (``1deg``) and torques (``0.01 N*m``) for a linkage commanded by an angle or a
    torque (returned as ``CommandStep``)."""

    def __init__(self):
        super().__init__("length", "mm")

    def get_metavar(self, param, ctx=None) -> str:
        return "STEP[,...]"

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        items = [item.strip() for item in str(value).split(",") if item.strip()]
        if not items:
            self.fail(f"{value!r}: expected one or more comma-separated steps", param, ctx)
        return [self._step(item, param, ctx) for item in items]

    def _step(self, item, param, ctx):
        from core.config import ANGLE, TORQUE, QuantityError, parse_quantity

        try:
            return parse_quantity(item, "length", "mm")
        except QuantityError as exc:
            for dim in (ANGLE, TORQUE):
                try:
                    return CommandStep(parse_quantity(item, dim), dim.name)
                except QuantityError:
                    pass
            self.fail(f"{item!r}: {exc}", param, ctx)


LENGTH = Quantity("length", "mm")
LENGTHS = QuantityList("length", "mm")
STEPS = StepList()


def paper_steps(steps):
    """``steps`` for the paper's finger: lengths only (a ``click.UsageError`` otherwise)."""
    for s in steps or ():
        if isinstance(s, CommandStep):
            raise click.UsageError(f"a QSM step of this config is a length (e.g. 20um), not "
                                   f"{'an' if s.dimension[0] in 'aeiou' else 'a'} {s.dimension}")
    return steps


def linkage_steps(steps, config):
    """``steps`` for a linkage config: each of the dimension of its command."""
    from core.linkage_study import command_unit

    want = {"rho0": "length", "angle0": "angle", "torque": "torque"}[config.command]
    for s in steps or ():
        got = s.dimension if isinstance(s, CommandStep) else "length"
        if got != want:
            raise click.UsageError(f"a QSM step of {config.path} is {'an' if want[0] in 'aeiou' else 'a'} "
                                   f"{want} ({config.command} in {command_unit(config)}), not {'an' if got[0] in 'aeiou' else 'a'} {got}")
    return [float(s) for s in steps] if steps else steps


# --- shared options ----------------------------------------------------------
def config_argument(required: bool = True):
    """The study config, a YAML file (``configs/README.md``)."""
    return click.argument("config", required=required, metavar="CONFIG" if required else "[CONFIG]")


def mechanism_option(multiple: bool = True, help_text: str | None = None):
    """``-m/--mechanism NAME``: a mechanism of the config (repeatable)."""
    return click.option(
        "-m", "--mechanism", "mechanisms" if multiple else "mechanism", multiple=multiple,
        metavar="NAME",
        help=help_text or "Mechanism of the config to run (repeat for several; default: all).")


def output_options(f):
    """``-o/--out DIR`` and ``--overwrite`` on a command (they also exist on ``finger`` itself)."""
    f = click.option("--overwrite", is_flag=True, default=None,
                     help="Replace files of an earlier run (refused by default).")(f)
    f = click.option("-o", "--out", type=OutFolder(), default=None, metavar="DIR",
                     help=f"Output folder (default: {DEFAULT_OUT}/).")(f)
    return f


class OutFolder(click.Path):
    """An output folder. An empty one (``-o ''``, an unset shell variable) is
    refused: click would read it as the current folder, silently."""

    def __init__(self):
        super().__init__(file_okay=False, path_type=Path)

    def convert(self, value, param, ctx):
        if isinstance(value, str) and not value.strip():
            self.fail("the output folder is empty ('')", param, ctx)
        return super().convert(value, param, ctx)


def resolve_output(out: Path | None, overwrite: bool | None) -> tuple[Path, bool]:
    """The output folder and overwrite flag: the command's, else ``finger``'s, else defaults."""
    s = settings()
    folder = out if out is not None else (s.out if s.out is not None else DEFAULT_OUT)
    return Path(folder), bool(overwrite) or s.overwrite


# --- progress ----------------------------------------------------------------
@contextmanager
def progress_bar(total: int, description: str):
    """A tqdm bar on stderr, yielded as a callback ``tick(label)``.

    Silent with ``-q`` or when stderr is not a terminal (pipes, CI, tests); tqdm is
    then not imported.
    """
    if settings().verbosity < 0 or not sys.stderr.isatty():
        yield lambda label: None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=description, unit="task", file=sys.stderr,
              leave=False, dynamic_ncols=True) as bar:
        def tick(label: str) -> None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(1)
        yield tick


def format_files(entries, folder: Path) -> str:
    """A short table of written files: name, kind, mechanism, step, rows."""
    lines = []
    for e in entries:
        step = e.get("step_label") or "-"
        lines.append(f"  {e['file']:<28} {e.get('kind', '-'):<5} {e.get('mechanism', '-'):<6} "
                     f"{step:<7} {e.get('rows', ''):>8} rows")
    return "\n".join([f"wrote {len(entries)} files to {folder}/ (manifest.json):", *lines])
