"""Birglen & Gosselin's force model against the KSM on the three-phalanx finger: the table.

    python bench/birglen_table.py        # or: python -m tests.birglen

Normal contact forces of the KSM (torque actuator, frictionless contacts of stiffness
k_c) and of f = J^-T T^-T t at the limiting grasp, with their relative errors; see
``tests/birglen.py`` (checked by ``tests/test_linkage_model.py::test_birglen_force_model``).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.birglen import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
