"""core.config: the paper's config gives the paper's numbers; bad configs give
one clear ConfigError naming the key and the value."""
from __future__ import annotations

import copy
import hashlib
import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import yaml

from core.config import (
    ANGLE, LENGTH, ConfigError, QuantityError, StudyConfig, load_config, parse_quantity,
)
from core.model.design import PARAMETERS, POSITIVE, FingerDesign, paper_design
from tests.conftest import deleting, setting

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
MECHANISMS = ("a", "b", "c", "d")


@pytest.fixture(scope="module")
def paper() -> StudyConfig:
    return load_config(PAPER)


def assert_same_design(got: FingerDesign, expected: FingerDesign) -> None:
    for f in fields(FingerDesign):
        want = getattr(expected, f.name)
        assert getattr(got, f.name) == pytest.approx(want, rel=1e-12, abs=0), f.name


# --- the paper's config ------------------------------------------------------
@pytest.mark.parametrize("name", MECHANISMS)
def test_paper_mechanisms_match_paper_design(paper, name):
    mechanism = paper.mechanisms[name]
    assert mechanism.name == name
    assert mechanism.description
    assert_same_design(mechanism.design, paper_design(name))
    assert mechanism.drawing.n == pytest.approx(0.030)


def test_paper_base_finger_is_mechanism_a(paper):
    assert_same_design(paper.finger, paper_design("a"))
    assert list(paper.mechanisms) == list(MECHANISMS)


def test_paper_spot_values(paper):
    a, b, c, d = (paper.mechanisms[m].design for m in MECHANISMS)
    assert a.k_1 == pytest.approx(1e-3)  # 1 N*mm/rad, reading R2 (docs/reading.md)
    assert a.phi == pytest.approx(math.radians(134.5))
    assert a.th_p0 == pytest.approx(math.pi / 4) and a.th_10 == pytest.approx(math.pi / 2)
    assert a.e == pytest.approx(6e-3) and a.c == pytest.approx(54e-3)
    assert b.k_c_p == b.k_c_q == pytest.approx(500.0)
    assert (c.k_p, c.k_1, c.k_4) == pytest.approx((1e-3, 2e-3, 1e-3))
    assert d.k_p == pytest.approx(4e-3) and d.k_2 == 0.0
    assert all(m.design.k_rho == pytest.approx(1e3) for m in paper.mechanisms.values())
    assert (a.x_pc, a.y_pc, a.x_qc, a.y_qc) == pytest.approx((15e-3, 20e-3, 15e-3, 65e-3))


def test_paper_sweep_qsm_and_drawing(paper):
    assert (paper.sweep.rho0_start, paper.sweep.rho0_stop) == pytest.approx((0.015, 0.035))
    assert paper.sweep.points == 201
    grid = paper.sweep.rho0_grid()
    assert grid.shape == (201,) and grid[0] == paper.sweep.rho0_start
    assert np.allclose(np.diff(grid), 1e-4)
    # decimal prefixes are rounded: 20 um is 2e-05, not 1.9999999999999998e-05
    assert paper.qsm_steps == (2e-4, 2e-5, 2e-6, 2e-7)
    assert paper.drawing.n == pytest.approx(0.030)


def test_qsm_variant_and_report_variants(paper, tmp_path):
    # the paper's algorithm is the default; configs/paper.yaml asks the report for five variants
    assert paper.qsm_variant == "paper"
    assert paper.report_variants == ("paper", "event", "corrector", "heun", "event+corrector")
    data = paper_data()
    data["qsm"]["variant"] = "Corrector + Event"  # any order and case: the registry's key
    del data["report"]
    cfg = load_config(write(tmp_path, data))
    assert cfg.qsm_variant == "event+corrector" and cfg.report_variants == ()
    assert cfg.resolved["qsm"]["variant"] == "event+corrector"
    assert cfg.resolved["report"] == {"variants": []}
    again = tmp_path / "resolved.yaml"
    again.write_text(yaml.safe_dump(cfg.resolved, sort_keys=False))
    assert load_config(again).qsm_variant == "event+corrector"


def test_paper_provenance(paper):
    raw = PAPER.read_bytes()
    assert paper.sha256 == hashlib.sha256(raw).hexdigest()
    assert paper.text == raw.decode("utf-8")
    assert paper.path == PAPER


def test_resolved_dumps_and_reloads_to_the_same_values(paper, tmp_path):
    dumped = yaml.safe_dump(paper.resolved, sort_keys=False)
    assert paper.resolved["finger"]["geometry"]["e"] == "0.006 m"
    assert paper.resolved["finger"]["stiffness"]["k_1"] == "0.001 N*m/rad"
    again = tmp_path / "resolved.yaml"
    again.write_text(dumped)
    reloaded = load_config(again)
    assert reloaded.finger == paper.finger
    assert reloaded.mechanisms == paper.mechanisms
    assert (reloaded.sweep, reloaded.qsm_steps) == (paper.sweep, paper.qsm_steps)
    assert (reloaded.qsm_variant, reloaded.report_variants) == (paper.qsm_variant, paper.report_variants)
    assert reloaded.resolved == paper.resolved


def test_separate_contact_stiffnesses(tmp_path):
    data = paper_data()
    data["finger"]["object"] = {"k_c_p": "1 kN/m", "k_c_q": "2e3 N/m",
                                "p_c": ["15 mm", "20 mm"], "q_c": ["1.5 cm", "0.065 m"]}
    data["mechanisms"] = {"x": {"object": {"k_c_q": "5 N/m"}}}
    design = load_config(write(tmp_path, data)).mechanisms["x"].design
    assert (design.k_c_p, design.k_c_q) == pytest.approx((1e3, 5.0))
    assert (design.x_qc, design.y_qc) == pytest.approx((0.015, 0.065))


# --- bad configs -------------------------------------------------------------
def paper_data() -> dict:
    return yaml.safe_load(PAPER.read_text())


def write(tmp_path: Path, data) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


BAD = {
    # id: (mutation, expected key, expected value shown, fragment of the message)
    "unknown key": (setting("finger.geometry.k_9", "1 mm"), "finger.geometry.k_9", "'1 mm'",
                    "allowed here: e, h, g, b, c, n, l_x, l_y, d_1, d_2, phi"),
    "unknown top key": (setting("plots", {}), "plots", "{}", "finger, mechanisms, sweep, qsm"),
    "unknown mechanism key": (setting("mechanisms.a.stiffnes", {}), "mechanisms.a.stiffnes",
                              "{}", "description, geometry, rest_angles, stiffness, object"),
    "missing key": (deleting("finger.stiffness.k_2"), "finger.stiffness.k_2", None, "missing"),
    "missing section": (deleting("sweep"), "sweep", None, "missing"),
    "missing k_c": (deleting("finger.object.k_c"), "finger.object.k_c", None, "missing"),
    "no units": (setting("finger.geometry.e", 6), "finger.geometry.e", "6", "has no unit"),
    "no units str": (setting("finger.rest_angles.th_20", "1.437"), "finger.rest_angles.th_20",
                     "'1.437'", "expected an angle"),
    "wrong dimension": (setting("mechanisms.a.stiffness.k_1", "1 N/m"),
                        "mechanisms.a.stiffness.k_1", "'1 N/m'",
                        "expected a torsional stiffness (e.g. '1 N*mm/rad')"),
    "energy is not torsional": (setting("finger.stiffness.k_1", "1 N*m"),
                                "finger.stiffness.k_1", "'1 N*m'", "torsional stiffness"),
    "length is not an angle": (setting("finger.geometry.phi", "5 mm"), "finger.geometry.phi",
                               "'5 mm'", "expected an angle"),
    "unknown unit": (setting("finger.geometry.b", "8 mmm"), "finger.geometry.b", "'8 mmm'",
                     "cannot be read"),
    "not finite": (setting("finger.geometry.b", "nan mm"), "finger.geometry.b", "'nan mm'",
                   "not finite"),
    "negative torsional": (setting("finger.stiffness.k_p", "-1 N*mm/rad"),
                           "finger.stiffness.k_p", "'-1 N*mm/rad'", "positive or zero"),
    "negative k_c": (setting("mechanisms.b.object.k_c", "-500 N/m"), "mechanisms.b.object.k_c",
                     "'-500 N/m'", "positive or zero"),
    "zero k_rho": (setting("finger.stiffness.k_rho", "0 N/m"), "finger.stiffness.k_rho",
                   "'0 N/m'", "must be positive"),
    "zero length": (setting("finger.geometry.c", "0 mm"), "finger.geometry.c", "'0 mm'",
                    "must be positive"),
    "negative length": (setting("mechanisms.c.geometry.d_1", "-10 mm"),
                        "mechanisms.c.geometry.d_1", "'-10 mm'", "must be positive"),
    "k_c twice": (setting("finger.object.k_c_p", "1 N/m"), "finger.object.k_c", "'1e6 N/m'",
                  "not both"),
    "bad point": (setting("finger.object.p_c", ["15 mm"]), "finger.object.p_c", "['15 mm']",
                  "point [x, y]"),
    "bad point item": (setting("finger.object.q_c", ["15 mm", "65"]), "finger.object.q_c[1]",
                       "'65'", "has no unit"),
    "start after stop": (setting("sweep.rho0_start", "40 mm"), "sweep.rho0_stop", "'35 mm'",
                         "greater than sweep.rho0_start ('40 mm')"),
    "start equals stop": (setting("sweep.rho0_stop", "1.5 cm"), "sweep.rho0_stop", "'1.5 cm'",
                          "greater than"),
    "one point": (setting("sweep.points", 1), "sweep.points", "1", "at least 2"),
    "fractional points": (setting("sweep.points", 20.5), "sweep.points", "20.5", "whole number"),
    "zero step": (setting("qsm.steps", ["0.2 mm", "0 um"]), "qsm.steps[1]", "'0 um'",
                  "must be positive"),
    "negative step": (setting("qsm.steps", ["-2 um"]), "qsm.steps[0]", "'-2 um'",
                      "must be positive"),
    "no steps": (setting("qsm.steps", []), "qsm.steps", "[]", "non-empty list"),
    "no mechanisms": (setting("mechanisms", {}), "mechanisms", "{}", "at least one"),
    "null mechanisms": (setting("mechanisms", None), "mechanisms", "None", "at least one"),
    "bad mechanism name": (setting("mechanisms", {"a/b": {}}), "mechanisms.a/b", "'a/b'",
                           "mechanism name"),
    "section not a mapping": (setting("finger.geometry", "6 mm"), "finger.geometry", "'6 mm'",
                              "must be a mapping"),
    "description not text": (setting("mechanisms.a.description", 3), "mechanisms.a.description",
                             "3", "must be a string"),
    "unknown qsm key": (setting("qsm.variants", ["event"]), "qsm.variants", "['event']",
                        "allowed here: steps, variant"),
    "unknown variant": (setting("qsm.variant", "euler"), "qsm.variant", "'euler'",
                        "unknown QSM variant; known: paper, event, corrector, heun, event+corrector"),
    "variant part twice": (setting("qsm.variant", "event+event"), "qsm.variant", "'event+event'",
                           "unknown QSM variant"),
    "variant not text": (setting("qsm.variant", 3), "qsm.variant", "3",
                         "expected the name of a QSM variant"),
    "report not a mapping": (setting("report", ["event"]), "report", "['event']",
                             "must be a mapping with keys: variants"),
    "unknown report key": (setting("report.figures", []), "report.figures", "[]",
                           "allowed here: variants"),
    "report variants not a list": (setting("report.variants", "event"), "report.variants", "'event'",
                                   "expected a list of QSM variant names"),
    "unknown report variant": (setting("report.variants", ["paper", "event+rk4"]), "report.variants[1]",
                               "'event+rk4'", "unknown QSM variant"),
    "report variant twice": (setting("report.variants", ["event+corrector", "corrector+event"]),
                             "report.variants[1]", "'corrector+event'", "'event+corrector' is listed twice"),
}


@pytest.mark.parametrize("mutate, key, shown, fragment", BAD.values(), ids=BAD.keys())
def test_bad_config_names_key_and_value(tmp_path, mutate, key, shown, fragment):
    data = copy.deepcopy(paper_data())
    mutate(data)
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    message = str(err)
    assert err.file == str(path) and err.key == key
    prefix = f"{path}: {key} = {shown}: " if shown is not None else f"{path}: {key}: "
    assert message.startswith(prefix), message
    assert fragment in message and "\n" not in message


def test_wrong_dimension_message_is_exactly_one_line(tmp_path):
    data = paper_data()
    data["mechanisms"]["a"]["stiffness"]["k_1"] = "1 N/m"
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_config(str(path))
    assert str(info.value) == (f"{path}: mechanisms.a.stiffness.k_1 = '1 N/m': "
                               "expected a torsional stiffness (e.g. '1 N*mm/rad')")
    assert info.value.value == "1 N/m"


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="no such file") as info:
        load_config(path)
    assert info.value.file == str(path) and info.value.key is None


def test_malformed_yaml_reports_its_line(tmp_path):
    text = "finger:\n  geometry:\n    e: [6 mm\n    h: 54 mm\nsweep: {}\n"
    with pytest.raises(ConfigError, match=r"line \d+, column \d+: invalid YAML") as info:
        load_config(write(tmp_path, text))
    assert info.value.key is None
    text = "finger:\n  geometry: {}\n   bad: indentation\n"
    with pytest.raises(ConfigError, match="line 3"):
        load_config(write(tmp_path, text))


def test_duplicate_yaml_key(tmp_path):
    text = PAPER.read_text().replace("    h: 54 mm\n", "    h: 54 mm\n    h: 55 mm\n", 1)
    with pytest.raises(ConfigError, match="duplicate key 'h'"):
        load_config(write(tmp_path, text))


@pytest.mark.parametrize("text", ["", "- finger\n- sweep\n"])
def test_top_level_must_be_a_mapping(tmp_path, text):
    with pytest.raises(ConfigError, match="the top level must be a mapping"):
        load_config(write(tmp_path, text))


def test_config_error_pickles():
    import pickle
    err = ConfigError("x.yaml", "sweep.points", "must be at least 2", 1)
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.key, again.value) == (str(err), "sweep.points", 1)


# --- parse_quantity ----------------------------------------------------------
@pytest.mark.parametrize("text, dimension, default, expected", [
    ("20um", "length", "m", 2e-5),
    ("0.02 mm", "length", "m", 2e-5),
    ("0.2", "length", "mm", 2e-4),
    (0.2, "length", "mm", 2e-4),
    ("20 um", LENGTH, None, 2e-5),
    ("1.5 cm", "length", None, 0.015),
    ("134.5 deg", "angle", None, math.radians(134.5)),
    ("1.437", ANGLE, "rad", 1.437),
    ("90", "angle", "deg", math.pi / 2),
    ("1 N*mm/rad", "torsional stiffness", None, 1e-3),
    ("2 N mm / rad", "torsional stiffness", None, 2e-3),
    ("1 N*mm/deg", "torsional stiffness", None, 180e-3 / math.pi),
    ("1e3 N/m", "linear stiffness", None, 1e3),
    ("1 kN/m", "linear stiffness", None, 1e3),
    ("-0.5 rad", "angle", None, -0.5),
])
def test_parse_quantity(text, dimension, default, expected):
    assert parse_quantity(text, dimension, default) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("text, dimension, default, fragment", [
    ("0.2", "length", None, "has no unit"),
    ("1 N*m", "torsional stiffness", None, "expected a torsional stiffness"),
    ("5 mm", "angle", None, "expected an angle (e.g. '134.5 deg')"),
    ("3 mm", "linear stiffness", None, "expected a linear stiffness"),
    ("abc", "length", "mm", "cannot be read"),
    ("", "length", "mm", "is empty"),
    ("inf mm", "length", None, "not finite"),
    (True, "length", "mm", "expected a length"),
    (["1 mm"], "length", "mm", "expected a length"),
])
def test_parse_quantity_errors(text, dimension, default, fragment):
    with pytest.raises(QuantityError, match=fragment.replace("(", r"\(").replace(")", r"\)")) as info:
        parse_quantity(text, dimension, default)
    assert info.value.value == text
    assert isinstance(info.value, ValueError)


def test_is_linkage_file_hands_its_document_to_the_loader_once(tmp_path):
    """``is_linkage_file`` then ``load_config`` (what every command does) parses the YAML
    once, and gives the config ``load_config`` alone gives; the document is handed over
    once only, and never for a file whose text changed in between."""
    from core import config as config_module

    path = tmp_path / "paper.yaml"
    path.write_text((Path(__file__).resolve().parents[1] / "configs" / "paper.yaml").read_text(encoding="utf-8"),
                    encoding="utf-8")
    alone = config_module.load_config(path)
    assert config_module.is_linkage_file(path) is False
    assert len(config_module._PARSED) == 1
    assert config_module.load_config(path).resolved == alone.resolved
    assert config_module._PARSED == {}
    config_module.is_linkage_file(path)
    path.write_text(path.read_text(encoding="utf-8").replace("points: 201", "points: 11"), encoding="utf-8")
    assert config_module.load_config(path).sweep.points == 11


# --- the parameter schema ------------------------------------------------------
SAMPLE_VALUES = {"m": ("7 mm", 7e-3), "rad": ("90 deg", math.pi / 2),
                 "N*m/rad": ("3 N*mm/rad", 3e-3), "N/m": ("2 kN/m", 2e3)}


def _set_parameter(data: dict, param, text) -> str:
    """Write ``text`` at the config place of schema parameter ``param``; returns its dotted key."""
    section = data["finger"][param.section]
    if param.point:
        key, index = param.point
        section[key][index] = text
        return f"finger.{param.section}.{key}[{index}]"
    section[param.key] = text
    return f"finger.{param.section}.{param.key}"


@pytest.mark.parametrize("param", PARAMETERS, ids=lambda p: p.name)
def test_each_schema_parameter_is_read_from_its_config_place_in_its_unit(tmp_path, param):
    from core.design_map import quantity

    text, si = SAMPLE_VALUES[param.unit]
    data = paper_data()
    data["mechanisms"] = {"a": {}}
    if param.name in ("k_c_p", "k_c_q"):  # the paper's config gives one k_c for both
        k_c = data["finger"]["object"].pop("k_c")
        data["finger"]["object"].update(k_c_p=k_c, k_c_q=k_c)
    key = _set_parameter(data, param, text)
    design = load_config(write(tmp_path, data)).finger
    assert getattr(design, param.name) == pytest.approx(si, rel=1e-15)
    assert quantity(key.removeprefix("finger.")).fields == (param.name,)
    assert quantity(param.name).dimension.si == param.unit
    if param.bound is None:
        return
    bad = "0 " + text.split()[1] if param.bound == POSITIVE else "-" + text
    _set_parameter(data, param, bad)
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, data))
    assert info.value.key == key and "must be positive" in str(info.value)
