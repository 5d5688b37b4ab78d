"""The QSM variants by name, importable without the kernels (a config or a command
line names them before ``core.model.jit`` fixes the kernel mode).

``core.model.qsm_variants.VARIANT_KERNELS`` maps the same names, in the same
order, to their kernels.
"""
from __future__ import annotations

DEFAULT_VARIANT = "paper"
VARIANT_DESCRIPTIONS = {
    "paper": "the paper's QSM: Euler step, contact tested at the end of the step (Sect. 3.3.3)",
    "event": "Euler step split at a contact event located by root finding: no penetration",
    "corrector": "Euler step + one Newton iteration on S = 0 at the new rho0 (K_M at the prediction)",
    "heun": "second-order (Heun) predictor, contact tested at the end of the step",
    "event+corrector": "corrector, with contact events located on the corrected path",
    "event+heun": "Heun predictor, with contact events located on its path",
    "heun+corrector": "Heun predictor + one Newton iteration",
    "event+heun+corrector": "Heun predictor + one Newton iteration, events located",
}
_PARTS = ("event", "heun", "corrector")
VARIANTS = tuple(VARIANT_DESCRIPTIONS)  # for click.Choice(VARIANTS)


def canonical_variant(name: str) -> str:
    """The registry key for a variant written in any order ("corrector+event" -> "event+corrector").

    Raises ValueError naming the variant and the known ones.
    """
    parts = [s.strip().lower() for s in str(name).split("+") if s.strip()]
    if parts == ["paper"]:
        return "paper"
    if not parts or len(set(parts)) != len(parts) or any(s not in _PARTS for s in parts):
        raise ValueError(f"unknown QSM variant {name!r} (known: {', '.join(VARIANTS)})")
    key = "+".join(s for s in _PARTS if s in parts)
    return key
