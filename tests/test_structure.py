"""How the closed-form model's modules depend on each other, read from their source:
the solvers are bound to the finger only through core.model.mechanism, and index
the workspace by name."""
import ast
from pathlib import Path

import pytest

MODEL = Path(__file__).resolve().parents[1] / "core" / "model"
# The generic modules: they hold no equation of the paper's finger.
SOLVERS = ("statics", "stiffness", "ksm", "qsm", "qsm_variants", "batch", "points", "api",
           "api_variants", "stepper", "dense", "workspace")


def _tree(name: str) -> ast.Module:
    return ast.parse((MODEL / f"{name}.py").read_text())


def _imports(tree: ast.Module):
    """(module, imported name) of every ``from .x import y`` and ``import x``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                yield node.module or "", alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, ""


@pytest.mark.parametrize("name", SOLVERS)
def test_solver_imports_no_provider_and_no_design_index(name):
    imports = list(_imports(_tree(name)))
    assert not [m for m, _ in imports if m.split(".")[-1] == "qg2011"]
    assert not [n for m, n in imports if m.split(".")[-1] == "design" and n.startswith("I_")]


@pytest.mark.parametrize("name", SOLVERS + ("qg2011",))
def test_workspace_is_indexed_by_name(name):
    """``ws[19]`` nowhere: a workspace subscript is one of workspace.py's W_* names."""
    bare = [node.lineno for node in ast.walk(_tree(name))
            if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)
            and node.value.id == "ws" and isinstance(node.slice, ast.Constant)]
    assert bare == []


def test_mechanism_re_exports_every_provider_name_the_solvers_use():
    """Every name a solver takes from core.model.mechanism exists there and in the provider."""
    from core.model import mechanism, qg2011

    used = {n for s in SOLVERS for m, n in _imports(_tree(s)) if m.split(".")[-1] == "mechanism"}
    assert used and all(hasattr(mechanism, n) and hasattr(qg2011, n) for n in used)
