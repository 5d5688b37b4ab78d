"""The ``finger`` command line, run for real (click's CliRunner and a subprocess),
then the files it wrote reopened and checked against the model."""
from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cli import main as cli_main
from cli.main import main
from cli.options import LENGTH, LENGTHS
from core.config import load_config
from core.model.api import ksm_sweep

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def finger(*args):
    """Run ``finger ARGS`` in-process; returns click's Result (stdout/stderr separate)."""
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def manifest(folder: Path) -> dict:
    return {e["file"]: e for e in json.loads((folder / "manifest.json").read_text())["files"]}


# --- the group ---------------------------------------------------------------
def test_help_lists_commands_without_importing_the_model():
    code = ("import sys\nfrom cli.main import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "print(sorted(m for m in ('numba', 'numpy', 'core.model.api', 'pint', 'pyarrow', 'yaml')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         check=True).stdout
    assert out.strip().endswith("[]")
    for name in ("sweep", "error-study", "check"):
        assert f"  {name} " in out


@pytest.mark.parametrize("command", ["sweep", "error-study", "check"])
def test_each_command_help_has_an_example(command):
    result = finger(command, "--help")
    assert result.exit_code == 0
    assert f"finger {command} " in result.stdout or f"finger {command}\n" in result.stdout
    assert "Example" in result.stdout


def test_step_help_states_units():
    result = finger("sweep", "--help")
    assert "20um" in result.stdout and "bare number = mm" in result.stdout


def test_missing_command_module_is_not_listed(monkeypatch):
    monkeypatch.setitem(cli_main.COMMANDS, "ghost", ("cli.no_such_module", "never there"))
    result = finger("--help")
    assert result.exit_code == 0 and "ghost" not in result.stdout
    result = CliRunner().invoke(main, ["ghost"])
    assert result.exit_code == 2 and "No such command" in result.stderr


def test_quantity_options_accept_units():
    assert LENGTH.convert("20um", None, None) == 2e-05
    assert LENGTH.convert("0.02 mm", None, None) == 2e-05
    assert LENGTH.convert("0.2", None, None) == pytest.approx(2e-4)  # bare number: mm
    assert LENGTHS.convert("0.2mm,20um, 2 um", None, None) == pytest.approx([2e-4, 2e-5, 2e-6])


def test_console_script_runs():
    exe = Path(sys.executable).with_name("finger")
    if not exe.exists():
        pytest.skip("finger is not installed in this environment")
    result = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and "finger" in result.stdout


# --- sweep -------------------------------------------------------------------
@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    result = finger("sweep", PAPER, "-m", "a", "-m", "d", "-o", out)
    assert result.exit_code == 0, result.output
    return out, result


def test_sweep_writes_parquet_mcap_and_manifest(swept):
    out, result = swept
    names = {"ksm_a.parquet", "ksm_a.mcap", "ksm_d.parquet", "ksm_d.mcap"}
    assert {p.name for p in out.iterdir()} == names | {"manifest.json"}
    files = manifest(out)
    assert set(files) == names
    sha = hashlib.sha256(PAPER.read_bytes()).hexdigest()
    for name, entry in files.items():
        assert entry["kind"] == "ksm" and entry["config_sha256"] == sha
        assert entry["mechanism"] == name.split("_")[1].split(".")[0]
        assert entry["rows"] == 203 and entry["timings"]["wall_s"] > 0
        assert entry["sha256"] == hashlib.sha256((out / name).read_bytes()).hexdigest()
    assert "ksm_a.parquet" in result.stdout


def test_sweep_values_are_the_models(swept):
    out, _ = swept
    cfg = load_config(PAPER)
    df = pd.read_parquet(out / "ksm_d.parquet")
    ref = ksm_sweep(cfg.mechanisms["d"].design, cfg.sweep.rho0_grid())
    np.testing.assert_array_equal(df["theta_q"].to_numpy(), ref["theta_q"])
    grid = df[~df["is_event"]]["rho0"].to_numpy()
    np.testing.assert_allclose(grid, np.linspace(0.015, 0.035, 201), rtol=0, atol=1e-15)
    np.testing.assert_allclose(df["tau_rho"], 1e3 * (df["rho"] - df["rho0"]), rtol=1e-12)
    assert df["residual_norm"].max() < 1e-10
    # mechanism (a): before the first contact the actuator follows its command
    # (Fig. 4: rho = rho0); (d) with its stiff k_p does not
    a = pd.read_parquet(out / "ksm_a.parquet")
    free = a[a["contact_state"] == 0]
    np.testing.assert_allclose(free["rho"], free["rho0"], atol=1e-6)
    assert (df[df["contact_state"] == 0]["rho"] - df["rho0"]).abs().max() > 1e-5


def test_sweep_refuses_to_overwrite_then_overwrites(swept):
    out, _ = swept
    before = (out / "ksm_a.parquet").read_bytes()
    result = finger("sweep", PAPER, "-m", "a", "-o", out)
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and "ksm_a.parquet: exists already" in result.stderr
    assert (out / "ksm_a.parquet").read_bytes() == before
    result = finger("--overwrite", "-q", "sweep", PAPER, "-m", "a", "-o", out)
    assert result.exit_code == 0 and result.stdout == ""
    assert set(manifest(out)) == {"ksm_a.parquet", "ksm_a.mcap", "ksm_d.parquet", "ksm_d.mcap"}
    pd.testing.assert_frame_equal(pd.read_parquet(out / "ksm_a.parquet"),
                                  pd.read_parquet(pd.io.common.BytesIO(before)))
    result = finger("sweep", PAPER, "-m", "d", "-o", out, "--overwrite")  # the command's own flag
    assert result.exit_code == 0, result.output


def test_sweep_paper_switching(tmp_path):
    result = finger("-o", tmp_path, "sweep", PAPER, "-m", "a", "--switching", "paper")
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(tmp_path / "ksm_a_paper.parquet")
    assert len(df) == 201 and not df["is_event"].any()
    # end-of-step switching: the rule is tested on the solution of the previous
    # step, so the contact shows one grid point late, the second after the exact
    # event at 21.637 mm (grid spacing 0.1 mm)
    first = df["rho0"][df["contact_state"] >= 1].iloc[0]
    assert first == pytest.approx(0.0218, abs=1e-12)
    # meanwhile th_p has passed th_pc with no contact spring: the finger penetrates
    late = df[(df["contact_state"] == 0) & (df["theta_p"] > math.atan2(20, 15))]
    assert late["rho0"].tolist() == pytest.approx([0.0217])
    assert manifest(tmp_path)["ksm_a_paper.parquet"]["model"] == "ksm-paper"


def test_sweep_qsm_steps(tmp_path):
    result = finger("sweep", PAPER, "-m", "b", "--model", "qsm", "--step", "0.2mm,20um",
                    "-o", tmp_path)
    assert result.exit_code == 0, result.output
    coarse = pd.read_parquet(tmp_path / "qsm_b_0.2mm.parquet")
    fine = pd.read_parquet(tmp_path / "qsm_b_20um.parquet")
    assert (len(coarse), len(fine)) == (101, 1001)
    assert fine["err_theta_p"].abs().max() < coarse["err_theta_p"].abs().max() / 3
    files = manifest(tmp_path)
    assert files["qsm_b_20um.mcap"]["step"] == 2e-05 and files["qsm_b_20um.mcap"]["kind"] == "qsm"
    assert files["qsm_b_20um.parquet"]["timings"]["iterations"] == 1000


def test_step_without_qsm_is_a_usage_error(tmp_path):
    result = finger("sweep", PAPER, "--step", "20um", "-o", tmp_path)
    assert result.exit_code == 2
    assert result.stderr.strip().startswith("error: --step applies to --model qsm only")
    assert result.stderr.count("\n") == 1
    result = finger("sweep", PAPER, "--model", "qsm", "--switching", "paper", "-o", tmp_path)
    assert result.exit_code == 2 and "--switching applies to --model ksm only" in result.stderr
    assert not any(tmp_path.iterdir())


def test_sweep_qsm_variant_event_corrector(tmp_path):
    """Issue 6's target through the CLI: event + corrector at 0.2 mm (100 steps) on
    mechanism (a) stays within 1e-6 rad of the exact KSM over the whole sweep."""
    result = finger("sweep", PAPER, "-m", "a", "--model", "qsm", "--step", "0.2mm",
                    "--variant", "corrector+event", "-o", tmp_path)
    assert result.exit_code == 0, result.output
    name = "qsm_a_0.2mm_event+corrector"
    assert set(manifest(tmp_path)) == {f"{name}.parquet", f"{name}.mcap"}
    df = pd.read_parquet(tmp_path / f"{name}.parquet")
    assert df["err_theta_p"].abs().max() < 1e-6
    # the two contact events are rows of their own, near the exact KSM's (21.637, 25.663 mm)
    events = df[df["is_event"]]
    assert events["contact_state"].tolist() == [1, 2]
    np.testing.assert_allclose(events["rho0"], [0.021637, 0.025663], atol=1e-6)
    # independently of the file's own reference columns: the exact KSM on the QSM grid
    grid = df[~df["is_event"]]
    cfg = load_config(PAPER)
    ref = ksm_sweep(cfg.mechanisms["a"].design, grid["rho0"].to_numpy()).grid_only()
    assert len(grid) == 101 and np.max(np.abs(grid["theta_p"].to_numpy() - ref["theta_p"])) < 1e-6
    entry = manifest(tmp_path)[f"{name}.parquet"]
    assert (entry["variant"], entry["model"], entry["kind"]) == ("event+corrector", "qsm-event+corrector", "qsm")
    assert entry["timings"]["iterations"] == 100 and entry["timings"]["newton_iterations"] > 100
    from core.datasets import parquet_metadata
    assert parquet_metadata(tmp_path / f"{name}.parquet")[1]["run"]["variant"] == "event+corrector"


def test_config_variant_names_the_qsm_runs(tmp_path):
    """qsm.variant of the config is the QSM algorithm of a sweep without --variant."""
    import yaml

    from core import study_plan

    data = yaml.safe_load(PAPER.read_text())
    data["qsm"]["variant"] = "heun"
    path = tmp_path / "heun.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = load_config(path)
    assert study_plan.planned_sweep_files(cfg, ["a"], "qsm", [2e-4]) == [
        "qsm_a_0.2mm_heun.parquet", "qsm_a_0.2mm_heun.mcap"]
    assert study_plan.planned_sweep_files(cfg, ["a"], "qsm", [2e-4], variant="paper") == [
        "qsm_a_0.2mm.parquet", "qsm_a_0.2mm.mcap"]
    assert study_plan.planned_sweep_files(cfg, ["a"]) == ["ksm_a.parquet", "ksm_a.mcap"]
    result = finger("sweep", path, "-m", "a", "--model", "qsm", "--step", "0.2mm", "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    entry = manifest(tmp_path / "out")["qsm_a_0.2mm_heun.parquet"]
    assert entry["variant"] == "heun" and entry["rows"] == 101


def test_variant_option_checks(tmp_path):
    result = finger("sweep", PAPER, "--variant", "event", "-o", tmp_path)
    assert result.exit_code == 2 and "--variant applies to --model qsm only" in result.stderr
    result = finger("sweep", PAPER, "--model", "qsm", "--variant", "euler", "-o", tmp_path)
    assert result.exit_code == 2 and "'euler' is not one of" in result.stderr
    assert result.stderr.count("\n") == 1
    result = finger("error-study", "--variants", "paper,rk4", "-o", tmp_path)
    assert result.exit_code == 2 and "rk4" in result.stderr
    assert not any(tmp_path.iterdir())


def test_variant_choices_are_the_registry():
    from cli.error_study import VariantList
    from cli.sweep import VariantChoice
    from core.model.api_variants import VARIANTS
    assert VariantChoice().choices == VARIANTS
    assert VariantList().convert("heun+event, paper,event+heun", None, None) == ["event+heun", "paper"]


# --- error-study -------------------------------------------------------------
def test_error_study_defaults_to_the_paper_and_mechanism_a(tmp_path):
    result = finger("error-study", "--steps", "0.2mm,20um", "-o", tmp_path)
    assert result.exit_code == 0, result.output
    files = manifest(tmp_path)
    assert set(files) == {"qsm_a_0.2mm.parquet", "qsm_a_0.2mm.mcap", "qsm_a_20um.parquet",
                          "qsm_a_20um.mcap", "error_a.parquet"}
    summary = files["error_a.parquet"]
    assert summary["kind"] == "error" and summary["steps"] == [2e-4, 2e-5]
    runs = summary["timings"]["runs"]
    assert [r["iterations"] for r in runs] == [100, 1000]
    assert all(r["wall_s"] > 0 and r["reference_wall_s"] > 0 for r in runs)
    assert all(r["reference_iterations"] > 0 for r in runs)
    table = pd.read_parquet(tmp_path / "error_a.parquet")
    # Fig. 6, 0.2 mm: a few mrad at most; the first-order QSM gains with smaller steps
    assert 1e-3 < table["max_abs_err_theta_p"][0] < 1e-2
    assert table["max_abs_err_theta_p"][1] < table["max_abs_err_theta_p"][0] / 3
    assert "max |th_p(QSM) - th_p(KSM)|" in result.stdout


def test_error_study_other_mechanism(tmp_path):
    result = finger("error-study", PAPER, "-m", "c", "--steps", "0.2mm", "-o", tmp_path)
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(tmp_path / "qsm_c_0.2mm.parquet")
    cfg = load_config(PAPER)
    ref = ksm_sweep(cfg.mechanisms["c"].design, df["rho0"].to_numpy()).grid_only()
    np.testing.assert_array_equal(df["ksm_theta_p"].to_numpy(), ref["theta_p"])


def test_error_study_variants_summary(tmp_path):
    variants = "paper,event,corrector,heun,event+corrector"
    result = finger("error-study", "--steps", "0.2mm,20um", "--variants", variants, "-o", tmp_path)
    assert result.exit_code == 0, result.output
    from core.datasets import parquet_units, variant_records
    from core.variant_study import RECORD_UNITS

    names = variants.split(",")
    files = manifest(tmp_path)
    stems = [f"qsm_a_{s}" + ("" if v == "paper" else f"_{v}") for s in ("0.2mm", "20um") for v in names]
    assert set(files) == {f"{n}.{x}" for n in stems for x in ("parquet", "mcap")} | {
        "error_a.parquet", "variants_a.parquet"}
    path = tmp_path / "variants_a.parquet"
    table = pd.read_parquet(path)
    assert len(table) == 10 and table["variant"].tolist() == names * 2
    units = parquet_units(path)
    assert all(units[c] == RECORD_UNITS[c] for c in table.columns if c in RECORD_UNITS)
    by = {(r.variant, r.step_m): r for r in table.itertuples()}
    for step in (2e-4, 2e-5):
        assert by[("event+corrector", step)].max_error_theta_p_rad < by[("paper", step)].max_error_theta_p_rad
        assert by[("corrector", step)].max_error_theta_p_rad < by[("paper", step)].max_error_theta_p_rad
        # each run's own dataset holds the same error as the summary, row for row
        run = pd.read_parquet(tmp_path / f"qsm_a_{'0.2mm' if step == 2e-4 else '20um'}_event+corrector.parquet")
        assert run[~run["is_event"]]["err_theta_p"].abs().max() == by[("event+corrector", step)].max_error_theta_p_rad
    assert by[("event+corrector", 2e-4)].max_error_theta_p_rad < 1e-6
    assert by[("event", 2e-4)].events == 2 and by[("paper", 2e-4)].events == 0
    # fitted orders, recomputed from the table: the paper's QSM first order, the corrector's about 2
    orders = {}
    for v in names:
        e = np.array([by[(v, s)].max_error_theta_p_rad for s in (2e-4, 2e-5)])
        orders[v] = float(np.log10(e[0] / e[1])) if (e > 1e-8).all() else None
        got = by[(v, 2e-4)].fitted_order_theta_p
        assert (np.isnan(got) if orders[v] is None else got == pytest.approx(orders[v], rel=1e-9)), v
    assert 0.5 < orders["paper"] < 1.2 and orders["corrector"] > 1.5 and orders["event+corrector"] is None
    listed = files["variants_a.parquet"]["fitted_orders"]
    assert listed.keys() == orders.keys() and listed["event+corrector"] is None
    assert all(listed[v] == pytest.approx(orders[v], rel=1e-9) for v in orders if orders[v] is not None)
    # the measured wall times are provenance (timings.runs), merged back by variant_records
    records = variant_records(path)
    # timed runs: the fewest whose steps add up to 20,000 (200 of 100 steps, 20 of 1,000)
    assert [r["repeats"] for r in records if r["variant"] == "paper"] == [200, 20]
    assert all(r["wall_time_s"] > 0 for r in records)
    assert [r["cost_ratio_to_paper"] for r in records if r["variant"] == "paper"] == [1.0, 1.0]
    assert "event+corrector" in result.stdout and "n/a" in result.stdout
    assert f"{orders['corrector']:.2f}" in result.stdout


# --- check -------------------------------------------------------------------
def test_check_prints_the_diagnostics():
    result = finger("check", PAPER, "-m", "a")
    assert result.exit_code == 0, result.output
    # workspace of Eq. (12) from the stated lengths (reading R7, docs/reading.md), computed here
    a, b, c, d = math.hypot(54, 10), 8.0, 54.0, 19.0
    lo = math.acos((a * a + d * d - (c - b) ** 2) / (2 * a * d))
    hi = math.acos((a * a + d * d - (b + c) ** 2) / (2 * a * d))
    assert f"[{lo:.4f}, {hi:.4f}] rad" in result.stdout
    assert "[0.9818, 1.8177]" in result.stdout  # the paper's printed range beside it
    # each reading the diagnostics apply is cited by its ID in the project's own docs
    assert "reading R7, docs/reading.md" in result.stdout and "reading R8, docs/reading.md" in result.stdout
    assert f"th_pc = {math.atan2(20, 15):.4f} rad" in result.stdout
    assert "l_p = 25.000 mm" in result.stdout
    assert "rho0 = 21.637, 25.663 mm" in result.stdout
    assert result.stdout.rstrip().endswith("ok: all 1 mechanism(s) can run")


def test_check_prints_the_closing_class_of_each_mechanism():
    result = finger("check", PAPER)
    assert result.exit_code == 0, result.output
    blocks = {b.split(":", 1)[0]: b for b in result.stdout.split("\nmechanism ")[1:]}
    want = {"a": "sequential", "b": "sequential", "c": "coupled", "d": "simultaneous"}
    cfg = load_config(PAPER)
    for name, kind in want.items():
        assert f"closing sequence: {kind} (th_q changes by" in blocks[name], name
        assert "no contact lost" in blocks[name] and "inside (margin" in blocks[name]
        # the th_q change quoted is measured on the exact KSM up to the first contact
        s = ksm_sweep(cfg.mechanisms[name].design, cfg.sweep.rho0_grid())
        first = int(np.flatnonzero(s["contact_state"] >= 1)[0])
        assert f"th_q changes by {s['theta_q'][first] - s['theta_q'][0]:.6g} rad" in blocks[name]


def test_ksm_datasets_carry_their_diagnostics(swept):
    """finger.diagnostics in the Parquet schema, the MCAP metadata and the manifest entry,
    each equal to core.diagnostics.diagnose of the model's sweep."""
    from core.datasets import parquet_diagnostics, read_mcap
    from core.diagnostics import diagnose

    out, _ = swept
    cfg = load_config(PAPER)
    files = manifest(out)
    for name in ("a", "d"):
        design = cfg.mechanisms[name].design
        want = diagnose(ksm_sweep(design, cfg.sweep.rho0_grid()), design).as_dict()
        assert parquet_diagnostics(out / f"ksm_{name}.parquet") == want
        assert files[f"ksm_{name}.parquet"]["diagnostics"] == want
        assert files[f"ksm_{name}.mcap"]["diagnostics"] == want
        meta = read_mcap(out / f"ksm_{name}.mcap")["metadata"]["finger"]
        assert json.loads(meta["diagnostics"]) == want
    assert parquet_diagnostics(out / "ksm_d.parquet")["closing_class"] == "simultaneous"


CHECK_SHARED = """
import dataclasses, os, sys
os.environ["FINGER_KERNELS"] = "python"
from core import checks
from core.config import load_config

def described(c):
    fields = {f.name: getattr(c, f.name) for f in dataclasses.fields(c)
              if f.name not in ("problems", "diagnostics")}
    return repr((fields, c.diagnostics.as_dict(), [str(p) for p in c.problems]))

here = []
run_here = checks.check_mechanism
checks.check_mechanism = lambda config, name: here.append(name) or run_here(config, name)
cfg = load_config(sys.argv[1])
checks.check_workers = lambda n: 3
shared = [described(c) for c in checks.check_config(cfg)]
in_parent = sorted(here)
checks.check_workers = lambda n: 1
alone = [described(c) for c in checks.check_config(cfg)]
print(shared == alone, len(shared), ",".join(in_parent))
"""


def test_a_check_shared_with_forked_children_is_the_check_done_alone(tmp_path):
    """Uncompiled, the mechanisms of a check are shared among the process and forked
    children: every field and diagnostic is the same as checked in one process (repr:
    the floats to the bit); the children's checks come back (here: mechanisms b and c of
    three workers), and one with a problem is checked again in the process itself."""
    text = PAPER.read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("\n  b:\n", "\n  c_far:\n    description: q_c out of reach\n"
                                "    object: {q_c: [15 mm, 35 mm]}\n  b:\n", 1))
    # a, b, c, d: this process checks a and d; a, c_far, b, c, d: a and c, then c_far again
    for config, parent in ((PAPER, "a,d"), (bad, "a,c,c_far")):
        out = subprocess.run([sys.executable, "-c", CHECK_SHARED, str(config)], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
        assert out[0] == "True", out
        assert out[2] == parent, out


def test_check_quiet_prints_nothing():
    result = finger("-q", "check", PAPER)
    assert result.exit_code == 0 and result.stdout == ""


def test_command_choices_match_the_library_registries():
    from cli import sweep
    from core import study_plan
    assert sweep.MODEL_CHOICES == tuple(study_plan.MODELS)
    assert sweep.SWITCHING_CHOICES == tuple(study_plan.SWITCHING)


def test_sweep_help_lists_the_variants():
    from core.model.api_variants import VARIANTS
    result = finger("sweep", "--help")
    assert "[" + "|".join(VARIANTS) + "]" in " ".join(result.stdout.split())


def test_bare_finger_shows_the_help():
    result = CliRunner().invoke(main, [])
    assert result.output.startswith("Usage: ") and "Commands:" in result.output
    assert not result.output.startswith("error:")
