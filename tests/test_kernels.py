"""The kernels compiled and uncompiled (``core.model.jit``, ``core.kernels``): the same
numbers to round-off, the mode each dataset records, and what "auto" picks."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core import kernels
from core.model import jit

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
THREE = ROOT / "configs" / "three-phalanx.yaml"
#: Largest |compiled - uncompiled| allowed: angles [rad] and lengths (event rho0) [m];
#: every other column relative to its largest magnitude.
ANGLE_TOL, LENGTH_TOL, RELATIVE_TOL = 1e-12, 1e-12, 1e-9

# Each paper mechanism's 201-point exact KSM sweep with its derived columns, and the
# three-phalanx linkage's first mechanism, written to an .npz: run in both modes.
SWEEPS = f"""
import sys
import numpy as np
from core.config import load_config
from core.linkage_config import load_linkage_config
from core.linkage_study import run_ksm
from core.model import api, jit
cfg = load_config({str(PAPER)!r})
out = {{}}
for m, mech in cfg.mechanisms.items():
    sweep = api.ksm_sweep(mech.design.as_vector(), cfg.sweep.rho0_grid())
    out.update({{f"{{m}}/{{k}}": v for k, v in sweep.columns.items()}})
lk = load_linkage_config({str(THREE)!r})
run = run_ksm(lk, next(iter(lk.mechanisms)))
out.update({{f"linkage/{{k}}": np.asarray(v[0], dtype=float) for k, v in run.columns.items()}})
out["mode"] = np.array(jit.mode())
out["numba"] = np.array("numba" in sys.modules)
np.savez(sys.argv[1], **out)
"""


def _sweeps_in(mode: str, path: Path) -> dict:
    env = {**os.environ, jit.ENV: mode}
    subprocess.run([sys.executable, "-c", SWEEPS, str(path)], cwd=ROOT, env=env, check=True)
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _column_unit(key: str) -> str:
    from core.model.api import COLUMN_UNITS

    name = key.split("/", 1)[1]
    if key.startswith("linkage/"):
        return "rad" if name.startswith(("angle_", "phalanx_")) else "other"
    return COLUMN_UNITS.get(name, "other")


def test_uncompiled_kernels_match_compiled_to_round_off(tmp_path):
    python = _sweeps_in("python", tmp_path / "python.npz")
    assert python["mode"] == "python" and not python["numba"]  # numba never imported
    compiled = _sweeps_in("compiled", tmp_path / "compiled.npz")
    assert compiled["mode"] == "compiled"
    keys = [k for k in compiled if "/" in k]
    assert set(keys) == {k for k in python if "/" in k} and len(keys) > 100
    worst = {}
    for key in keys:
        a, b = compiled[key].astype(float), python[key].astype(float)
        assert a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b)), key
        diff = float(np.nanmax(np.abs(a - b), initial=0.0))
        unit = _column_unit(key)
        if unit == "rad":
            assert diff <= ANGLE_TOL, (key, diff)
        elif unit == "m":
            assert diff <= LENGTH_TOL, (key, diff)
        else:
            assert diff <= RELATIVE_TOL * max(1.0, float(np.nanmax(np.abs(a), initial=0.0))), (key, diff)
        worst[key] = diff
    # The contact events (rows with is_event = 1) are located at the same rho0.
    for m in "abcd":
        ev = compiled[f"{m}/is_event"] == 1.0
        assert ev.sum() >= 1
        assert np.max(np.abs(compiled[f"{m}/rho0"][ev] - python[f"{m}/rho0"][ev])) <= LENGTH_TOL


def _provenance(path: Path) -> dict:
    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[b"finger.provenance"])


@pytest.mark.parametrize("config, mechanisms, dataset", [
    (PAPER, ["-m", "a"], "ksm_a.parquet"),
    (THREE, [], "ksm_stick.parquet"),
    (THREE, ["-m", "stick", "--model", "qsm", "--step", "5deg"], "qsm_stick_5deg.parquet"),
], ids=["paper", "three-phalanx", "three-phalanx-qsm"])
def test_auto_runs_a_small_sweep_uncompiled_and_says_so(tmp_path, config, mechanisms, dataset):
    env = {**os.environ, jit.ENV: "auto", kernels.BACKGROUND_ENV: "0"}
    code = ("import sys, atexit\n"
            "atexit.register(lambda: print('numba imported:', 'numba' in sys.modules))\n"
            "from cli.main import main\n"
            "sys.argv[0] = 'finger'\n"
            "main()\n")
    proc = subprocess.run([sys.executable, "-c", code, "-o", str(tmp_path), "sweep", str(config), *mechanisms],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "numba imported: False" in proc.stdout
    assert _provenance(tmp_path / dataset)["kernels"] == "python"
    assert json.loads((tmp_path / "manifest.json").read_text())["last_run"]["kernels"] == "python"


def test_compiled_run_says_so(tmp_path):
    from click.testing import CliRunner

    from cli.main import main

    result = CliRunner().invoke(main, ["-o", str(tmp_path), "sweep", str(PAPER), "-m", "b"])
    assert result.exit_code == 0, result.output
    assert _provenance(tmp_path / "ksm_b.parquet")["kernels"] == "compiled"  # this process' mode


def test_auto_picks_python_for_small_runs_only():
    from core.config import load_config
    from core.study_plan import run_work

    cfg = load_config(PAPER)
    assert run_work(cfg, ["a"]) == 201
    assert run_work(cfg) == 4 * 201
    assert run_work(cfg, ["a"], "qsm", [0.2e-3]) == 2 * 101
    assert kernels.auto_mode(run_work(cfg)) == "python"
    assert kernels.auto_mode(run_work(cfg, ["a"], "qsm", [0.2e-3, 20e-6])) == "python"
    assert kernels.auto_mode(run_work(cfg, ["a"], "qsm")) == "compiled"  # the paper's steps, to 0.2 um
    assert kernels.auto_mode(kernels.PYTHON_MAX_WORK + 1) == "compiled"


def test_auto_sizes_a_linkage_run_as_the_papers():
    import math

    from core.linkage_study import run_work

    # configs/three-phalanx.yaml: 111 points from 0 to 110 deg, QSM steps 1 and 0.1 deg,
    # mechanisms stick and frictionless.
    assert run_work(THREE) == 2 * 111
    assert run_work(THREE, ["stick"], "qsm") == 2 * ((110 + 1) + (1100 + 1))
    assert run_work(THREE, None, "qsm", [math.radians(5)], variants=3) == 2 * 2 * 23 * 3
    one_step = run_work(THREE, ["stick"], "qsm", [math.radians(5)]) * kernels.LINKAGE_WEIGHT
    assert kernels.auto_mode(one_step) == "python"
    assert kernels.auto_mode(run_work(THREE, None, "qsm") * kernels.LINKAGE_WEIGHT) == "compiled"


def test_a_process_keeps_its_kernel_mode():
    assert jit.mode() == "compiled"  # conftest: the tests run compiled
    assert jit.choose("compiled") == "compiled"
    with pytest.raises(jit.KernelModeError, match="already loaded compiled"):
        jit.choose("python")
    assert kernels.choose(0.0) == "compiled"  # auto keeps the mode already fixed


def test_kernel_mode_from_the_environment(monkeypatch):
    monkeypatch.setenv(jit.ENV, " Python ")
    assert jit.requested() == "python"
    monkeypatch.setenv(jit.ENV, "")
    assert jit.requested() == "auto"
    monkeypatch.setenv(jit.ENV, "fast")
    with pytest.raises(jit.KernelModeError, match="FINGER_KERNELS='fast'"):
        jit.requested()


def test_uncompiled_math_returns_nan_outside_the_domain_as_numba_does():
    names = jit._python_names()
    assert np.isnan(names["sqrt"](-1.0)) and names["sqrt"](4.0) == 2.0
    assert np.isnan(names["acos"](1.0 + 1e-12)) and names["acos"](1.0) == 0.0
    assert names["borrowed"](ROOT) is ROOT and list(names["prange"](3)) == [0, 1, 2]


def test_background_compile_runs_one_at_a_time(tmp_path, monkeypatch):
    """A detached compile that finds the lock held exits without compiling, and a run
    waiting for the cache sees the lock until it is released."""
    import fcntl

    from core import warmup

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert warmup.wait_for_detached(timeout=0.0)  # no lock file: nothing runs
    with open(tmp_path / warmup.LOCK_NAME, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        warmup.compile_detached(["ksm", "qsm", "linkage"])  # returns at once: the lock is held
        assert not list(tmp_path.glob("finger-*.compiled"))
        assert not warmup.wait_for_detached(timeout=0.3)
    assert warmup.wait_for_detached(timeout=0.0)


def test_background_compile_starts_only_for_missing_groups(tmp_path, monkeypatch):
    from core import warmup

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    for group in warmup.DETACHED_GROUPS:
        warmup._stamp(tmp_path, group).touch()
    assert not warmup.start_detached(warmup.DETACHED_GROUPS)  # every group compiled already


def test_a_singular_design_fails_alike_uncompiled(tmp_path):
    """Every joint stiffness zero: K_M is singular; both modes report the division by zero
    (tests/test_bad_input.py checks the compiled one)."""
    import yaml

    data = yaml.safe_load(PAPER.read_text())
    data["mechanisms"]["a"]["stiffness"]["k_1"] = "0 N*mm/rad"
    config = tmp_path / "singular.yaml"
    config.write_text(yaml.safe_dump(data))
    env = {**os.environ, kernels.BACKGROUND_ENV: "0"}
    proc = subprocess.run([sys.executable, "-m", "cli.main", "--kernels", "python", "-o", str(tmp_path),
                           "sweep", str(config), "-m", "a"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 3, proc.stderr
    assert "mechanism a (ksm-exact): numerical failure in the model (division by zero)" in proc.stderr


def test_bound_call_is_the_kernels_entry_point_for_the_types_given():
    """``jit.bound_call`` (what the steppers call at each step): the compiled entry point
    for the types of the arguments given, which computes what the dispatcher does."""
    import numpy as np

    from core.model import jit

    @jit.njit(cache=False)
    def add_into(out, x):
        out[0] += x
        return out[0]

    out = np.zeros(1)
    bound = jit.bound_call(add_into, (out, 0.0))
    if jit.mode() == jit.PYTHON:
        assert bound is add_into
    else:
        assert bound is not add_into and len(add_into.signatures) == 1
    assert bound(out, 2.5) == 2.5 and add_into(out, 0.5) == 3.0 and out[0] == 3.0
