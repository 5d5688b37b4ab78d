"""``finger export mjcf``: a linkage config's mechanism as a MuJoCo MJCF model (``core.mjcf``).

Writing the XML needs no MuJoCo (it is text); loading it does
(``pip install finger[mujoco]``). What is exported: docs/mujoco.md.
"""
from __future__ import annotations

from pathlib import Path

import click

from cli.options import config_argument, say, settings

#: A bare --command number: in the unit of the actuator's command.
BARE_UNIT = {"prismatic": "mm", "rotary": "deg", "torque": "N*m"}


class NeedsMujoco(click.ClickException):
    """A command that needs the optional ``mujoco`` package: exit 2 (invalid input)."""

    exit_code = 2

    def __init__(self, what: str):
        super().__init__(f"{what} needs MuJoCo, which is not installed: pip install finger[mujoco]")


def require_mujoco(what: str):
    """The ``mujoco`` module, or ``NeedsMujoco``."""
    try:
        import mujoco
    except ImportError as exc:
        raise NeedsMujoco(what) from exc
    return mujoco


@click.group("export")
def command():
    """Export a linkage config to another engine's format."""


@command.command("mjcf")
@config_argument()
@click.option("-m", "--mechanism", default=None, metavar="NAME",
              help="Mechanism of the config (default: the first).")
@click.option("--command", "command_text", default=None, metavar="QUANTITY",
              help="The actuator's command (rho0, angle0 or torque) with units: 25 mm, 40 deg, "
                   "0.05 N*m (bare number: mm, deg or N*m). Default: the command that leaves "
                   "the actuator unloaded at the rest configuration.")
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False, path_type=Path),
              required=True, metavar="FILE.xml", help="The MJCF file to write.")
@click.option("--overwrite", is_flag=True, default=None, help="Replace an existing file.")
@click.option("--load", is_flag=True,
              help="Load the written model with MuJoCo and print its size (needs finger[mujoco]).")
def mjcf(config, mechanism, command_text, output, overwrite, load):
    """Write mechanism M of a linkage CONFIG (or of the paper's config, laid out as a
    linkage) as a MuJoCo MJCF model (FILE.xml): hinges whose qpos is the tool's q,
    loops as equality constraints, springs, the actuator and the contacts as tendon
    springs, at the rest configuration (docs/mujoco.md).
    Writing needs no MuJoCo; --load does.

    \b
    Example:
      finger export mjcf configs/paper.yaml -m a --command 25mm -o a.xml
    """
    mujoco = require_mujoco("finger export mjcf --load") if load else None
    from core.config import parse_quantity
    from core.linkage_config import COMMANDS
    from core.paper_linkage import load_any_linkage
    from core.mjcf import export_mjcf
    from core.output import atomic_write_bytes
    from core.study_plan import StudyInputError

    cfg = load_any_linkage(config)
    name = mechanism or next(iter(cfg.mechanisms))
    if name not in cfg.mechanisms:
        raise StudyInputError(f"--mechanism {name!r}: not in {config}; its mechanisms: "
                              f"{', '.join(cfg.mechanisms)}")
    compiled = cfg.mechanisms[name]
    kind = compiled.names.actuator
    u = None
    if command_text is not None:
        try:
            u = parse_quantity(command_text.strip(), COMMANDS[kind][1], BARE_UNIT[kind])
        except Exception as exc:  # QuantityError: exit 2 with the option named
            raise click.BadParameter(f"{command_text!r}: {exc}", param_hint="--command") from exc
    if output.exists() and not (overwrite or settings().overwrite):
        raise StudyInputError(f"{output} exists (use --overwrite to replace it)")
    output.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(output, export_mjcf(compiled, u).encode("utf-8"))
    hinges, loops = compiled.linkage.tj_parent.shape[0], compiled.linkage.cut_a.shape[0]
    say(f"wrote {output}: mechanism {name!r} of {config} as MJCF "
        f"({hinges} hinge{'s' * (hinges != 1)}, {loops} loop{'s' * (loops != 1)})")
    if mujoco is not None:
        model = mujoco.MjModel.from_xml_path(str(output))
        say(f"loaded with MuJoCo {mujoco.__version__}: nq {model.nq}, {model.neq} equality "
            f"constraints, {model.ntendon} tendons, {model.nu} actuators")
