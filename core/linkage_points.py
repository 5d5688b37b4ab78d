"""The named points of a compiled linkage's bodies, parsed to SI: what a drawing needs.

``core.linkage_config`` compiles only the points the kernels use (joints, spring
ends, contact segments) into the ``Linkage`` arrays; a drawing wants every point
of every body (outlines, tips). This reads them from ``CompiledLinkage.values``
(the description with the mechanism's overrides, already checked by
``load_linkage_config``) with ``core.config.parse_quantity``, and hands the
model layer (``core.model.linkage.layout``) plain arrays keyed by body index.
"""
from __future__ import annotations

import numpy as np

from core.config import LENGTH, parse_quantity
from core.linkage_config import CompiledLinkage


def body_points(compiled: CompiledLinkage) -> dict[int, dict[str, np.ndarray]]:
    """{body index (``names.bodies`` order, 0 = ground): {point name: (x, y) [m] in the
    body's frame}} for every point the description gives."""
    index = {b: i for i, b in enumerate(compiled.names.bodies)}
    return {index[name]: {str(p): np.array([parse_quantity(v, LENGTH) for v in xy])
                          for p, xy in body["points"].items()}
            for name, body in compiled.values["bodies"].items()}


def point_index(compiled: CompiledLinkage) -> dict[str, tuple[int, str]]:
    """'body.point' -> (body index, point name), the keys of ``layout.point_positions``."""
    index = {b: i for i, b in enumerate(compiled.names.bodies)}
    return {f"{name}.{p}": (index[name], str(p))
            for name, body in compiled.values["bodies"].items() for p in body["points"]}
