"""Property: whatever a config's quantities hold, ``finger check`` and a 21-point
``finger sweep`` end with exit 0, 2 or 3, one line of error at most, never a
traceback or an "internal error", and never leave a temporary file.

Configs are ``configs/paper.yaml`` with one to three of its quantities perturbed:
scaled (a little or by many orders of magnitude), negated, given the wrong unit,
no unit, text that is not a number, a power chain, a huge value, NaN or
infinity, or a value of the wrong YAML type. The default run checks
DEFAULT_EXAMPLES configs with a fixed seed (under a minute); ``pytest -m slow``
checks SLOW_EXAMPLES.
"""
from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
RAW = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())
RAW["sweep"]["points"] = 21
DEFAULT_EXAMPLES, SLOW_EXAMPLES = 1000, 5000


def quantity_paths(node, prefix=()) -> list[tuple]:
    """The path (keys and list indices) of every quantity string in the config."""
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in quantity_paths(v, (*prefix, k))]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in quantity_paths(v, (*prefix, i))]
    is_quantity = isinstance(node, str) and node[:1].isdigit() and " " in node
    return [prefix] if is_quantity or prefix == ("sweep", "points") else []


PATHS = quantity_paths(RAW)
WRONG_UNITS = ["m", "mm", "deg", "rad", "N/m", "N*mm/rad", "N", "s", "kg", "m**2", "1/m"]


def scaled(value: str, factor: float) -> str:
    number, _, unit = value.partition(" ")
    return f"{float(number) * factor!r} {unit}".strip()


@st.composite
def perturbation(draw, original):
    """A new value for a quantity whose config text is ``original``."""
    text = str(original)
    number, _, unit = text.partition(" ")
    kind = draw(st.sampled_from(["near", "orders", "negative", "unit", "bare", "text", "chain",
                                 "huge", "nan", "type", "zero"]))
    if kind == "near":
        return scaled(text, draw(st.floats(0.5, 2.0)))
    if kind == "orders":
        return scaled(text, 10.0 ** draw(st.integers(-30, 30)))
    if kind == "negative":
        return scaled(text, -draw(st.floats(0.01, 100.0)))
    if kind == "unit":
        return f"{number} {draw(st.sampled_from(WRONG_UNITS))}"
    if kind == "bare":
        return draw(st.one_of(st.integers(-10**40, 10**40), st.floats(allow_nan=True)))
    if kind == "text":
        return draw(st.text(alphabet="0123456789e.+-*/^() abcmNrad", max_size=24))
    if kind == "chain":
        return f"{draw(st.integers(2, 99))}**{draw(st.integers(2, 99))}**" \
               f"{draw(st.integers(2, 99))} {unit}"
    if kind == "huge":
        return draw(st.sampled_from([f"1e308 {unit}", f"1e400 {unit}", f"-1e308 {unit}",
                                     f"{'9' * 400} {unit}", f"inf {unit}"]))
    if kind == "nan":
        return f"nan {unit}"
    if kind == "zero":
        return f"0 {unit}"
    return draw(st.sampled_from([None, True, [], {}, [1, 2], {"a": 1}, "", 10**30]))


@st.composite
def perturbed_config(draw):
    data = copy.deepcopy(RAW)
    for path in draw(st.lists(st.sampled_from(PATHS), min_size=1, max_size=3, unique=True)):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = draw(perturbation(node[path[-1]]))
    return data


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_ends_cleanly(result) -> None:
    assert result.exit_code in (0, 2, 3), (result.exit_code, result.output)
    assert "Traceback" not in result.output and "internal error" not in result.stderr, result.output
    if result.exit_code:
        assert result.stderr.count("\n") == 1, result.stderr


def check_config_ends_cleanly(data) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        config, out = Path(tmp) / "perturbed.yaml", Path(tmp) / "out"
        config.write_text(yaml.safe_dump(data, sort_keys=False))
        checked = run("check", config, "-m", "a")
        assert_ends_cleanly(checked)
        swept = run("sweep", config, "-m", "a", "-o", out)
        assert_ends_cleanly(swept)
        left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
        expected = ["ksm_a.mcap", "ksm_a.parquet", "manifest.json"] if swept.exit_code == 0 else []
        assert left == expected, left  # no temporary file, no partial run


def property_settings(examples: int) -> settings:
    """A fixed seed (the same configs every run), no example database, no deadline."""
    return settings(max_examples=examples, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@property_settings(DEFAULT_EXAMPLES)
@given(perturbed_config())
def test_any_perturbed_config_ends_cleanly(data):
    check_config_ends_cleanly(data)


@pytest.mark.slow
@property_settings(SLOW_EXAMPLES)
@given(perturbed_config())
def test_any_perturbed_config_ends_cleanly_many(data):
    check_config_ends_cleanly(data)
