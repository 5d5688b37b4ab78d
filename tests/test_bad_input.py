"""Bad input through the real ``finger`` CLI: one line on stderr naming the file
and key/value (or rho0 and mechanism), exit 2 (invalid input) or 3 (numerical
failure), no traceback without --debug, and nothing lost: the outputs of an
earlier run stay byte for byte, and no partial or temporary file is left."""
from __future__ import annotations

import copy
import hashlib
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from tests.conftest import deleting, setting

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
RAW = yaml.safe_load(PAPER.read_text())


def finger(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def snapshot(folder: Path) -> dict[str, str]:
    """Every file of ``folder`` (hidden ones included) -> SHA-256 of its bytes."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """An output folder holding a successful earlier run (KSM of mechanism a)."""
    out = tmp_path_factory.mktemp("earlier")
    assert finger("sweep", PAPER, "-m", "a", "-o", out).exit_code == 0
    return out, snapshot(out)


def write_config(folder: Path, change) -> Path:
    """The paper's config with ``change(data)`` applied, written to ``folder/bad.yaml``."""
    data = copy.deepcopy(RAW)
    change(data)
    path = folder / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def assert_one_line_error(result, code: int, *needles: str) -> str:
    assert result.exit_code == code, result.output
    assert result.stdout == ""
    err = result.stderr
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def assert_intact(earlier) -> None:
    out, before = earlier
    assert snapshot(out) == before  # same files, same bytes, no .tmp leftovers


# (case, change, exit code, words the message must contain)
CONFIG_CASES = [
    ("unknown key", setting("finger.geometry.zz", "1 mm"), 2,
     ["finger.geometry.zz", "unknown key"]),
    ("missing key", deleting("finger.geometry.e"), 2, ["finger.geometry.e", "missing"]),
    ("no unit", setting("mechanisms.a.stiffness.k_1", 1), 2,
     ["mechanisms.a.stiffness.k_1 = 1", "has no unit"]),
    ("length in N/m", setting("finger.geometry.e", "6 N/m"), 2,
     ["finger.geometry.e = '6 N/m'", "expected a length"]),
    ("negative stiffness", setting("mechanisms.a.stiffness.k_1", "-1 N*mm/rad"), 2,
     ["mechanisms.a.stiffness.k_1 = '-1 N*mm/rad'", "must be positive or zero"]),
    ("p_c out of reach", setting("finger.object.p_c", ["50 mm", "50 mm"]), 2,
     ["finger.object.p_c = ['50 mm', '50 mm']", "mechanism a", "cannot reach p_c"]),
    ("q_c out of reach", setting("finger.object.q_c", ["15 mm", "35 mm"]), 2,
     ["finger.object.q_c = ['15 mm', '35 mm']", "mechanism a", "cannot reach q_c"]),
    ("sweep leaves the workspace", setting("sweep.rho0_start", "5 mm"), 2,
     ["sweep.rho0_start = '5 mm'", "mechanism a", "four-bar workspace", "rho0 = 5 mm"]),
    ("Newton fails", setting("mechanisms.a.object.k_c", "1e13 N/m"), 3,
     ["mechanism a", "no static equilibrium", "rho0 = 21.637"]),
    # case 4 of the fault table: a kernel dividing by zero is a numerical failure
    ("a singular design", setting("mechanisms.a.stiffness.k_1", "0 N*mm/rad"), 3,
     ["mechanism a (ksm-exact)", "numerical failure in the model (division by zero)"]),
]


@pytest.mark.parametrize("case, change, code, needles", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_bad_config_through_sweep(earlier, tmp_path, case, change, code, needles):
    config = write_config(tmp_path, change)
    # --overwrite: the run may replace the earlier files, so only the atomic
    # commit can keep them intact when it fails.
    result = finger("--overwrite", "sweep", config, "-m", "a", "-o", earlier[0])
    assert_one_line_error(result, code, str(config), *needles)
    assert_intact(earlier)


def test_malformed_yaml(earlier, tmp_path):
    config = tmp_path / "broken.yaml"
    config.write_text("finger:\n  geometry: {e: 6 mm\nsweep: [\n")
    result = finger("--overwrite", "sweep", config, "-o", earlier[0])
    assert_one_line_error(result, 2, str(config), "invalid YAML", "line ")
    assert_intact(earlier)


def test_missing_config_file(earlier, tmp_path):
    result = finger("sweep", tmp_path / "nope.yaml", "-o", earlier[0])
    assert_one_line_error(result, 2, "nope.yaml", "no such file")


def test_unknown_mechanism(earlier):
    result = finger("--overwrite", "sweep", PAPER, "-m", "z", "-o", earlier[0])
    assert_one_line_error(result, 2, str(PAPER), "mechanisms.z", "this config has: a, b, c, d")
    assert_intact(earlier)


def test_step_with_wrong_unit(earlier):
    result = finger("sweep", PAPER, "--model", "qsm", "--step", "1 N/m", "-o", earlier[0])
    assert_one_line_error(result, 2, "--step", "'1 N/m'", "expected a length")
    assert_intact(earlier)


def test_step_larger_than_the_sweep(earlier):
    result = finger("error-study", "--steps", "50mm", "-o", earlier[0])
    assert_one_line_error(result, 2, "QSM step 50mm", "larger than the sweep")
    assert_intact(earlier)


def test_output_folder_is_a_file(tmp_path):
    target = tmp_path / "taken"
    target.write_text("not a folder")
    result = finger("sweep", PAPER, "-m", "a", "-o", target)
    assert result.exit_code == 2 and result.stderr.count("\n") == 1
    assert target.read_text() == "not a folder"


def test_newton_failure_with_debug_shows_the_traceback(earlier, tmp_path):
    config = write_config(tmp_path, setting("mechanisms.a.object.k_c", "1e13 N/m"))
    result = finger("--debug", "--overwrite", "sweep", config, "-m", "a", "-o", earlier[0])
    assert result.exit_code == 3
    assert "Traceback" in result.stderr and "EquilibriumNotFound" in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(f"error: {config}: mechanism a")
    assert_intact(earlier)


def test_interrupt_leaves_no_partial_files(earlier, monkeypatch):
    """Ctrl-C while the MCAP is half written: exit 130, nothing of the run appears."""
    import core.datasets

    real = core.datasets.write_mcap

    def interrupted(path, *args, **kwargs):
        Path(path).write_bytes(b"\x89MCAP0\r\n half a recording")
        raise KeyboardInterrupt

    monkeypatch.setattr(core.datasets, "write_mcap", interrupted)
    result = finger("--overwrite", "sweep", PAPER, "-m", "a", "-o", earlier[0])
    monkeypatch.setattr(core.datasets, "write_mcap", real)
    assert result.exit_code == 130
    assert "interrupted" in result.stderr and result.stderr.count("\n") == 1
    assert_intact(earlier)


def test_bad_input_through_the_console_script(earlier, tmp_path):
    """The same contract from a real process: exit status and a single stderr line."""
    config = write_config(tmp_path, setting("finger.geometry.e", "6 N/m"))
    exe = Path(sys.executable).with_name("finger")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    proc = subprocess.run([*cmd, "--overwrite", "sweep", str(config), "-o", str(earlier[0])],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "finger.geometry.e = '6 N/m'" in proc.stderr
    assert_intact(earlier)


def test_real_sigint_in_a_process(earlier):
    """A real SIGINT (what Ctrl-C sends) in the middle of writing: exit 130, nothing lost."""
    code = f"""
import os, signal, sys, time
import core.datasets
def interrupted(path, *args, **kwargs):
    open(path, "wb").write(b"half a recording")
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(30)  # the signal arrives first
core.datasets.write_mcap = interrupted
from cli.main import main
from tests.conftest import deleting, setting
main(["--overwrite", "sweep", {str(PAPER)!r}, "-m", "a", "-o", {str(earlier[0])!r}])
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip() == "error: interrupted; files of this run were not written"
    assert_intact(earlier)


def test_failed_run_does_not_leave_a_new_folder(tmp_path, monkeypatch):
    config = write_config(tmp_path, setting("mechanisms.a.object.k_c", "1e13 N/m"))
    result = finger("sweep", config, "-m", "a", "-o", tmp_path / "new" / "deeper")
    assert result.exit_code == 3
    assert not (tmp_path / "new").exists()
    # interrupted while writing, after the folders were made
    import core.datasets

    def interrupted(path, *args, **kwargs):
        Path(path).write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(core.datasets, "write_mcap", interrupted)
    result = finger("sweep", PAPER, "-m", "a", "-o", tmp_path / "new" / "deeper")
    assert result.exit_code == 130
    assert not (tmp_path / "new").exists()


# --- hostile input: bounded in time and memory, exit 2 naming the key ----------
# (the cases of the project's fault table, issue 12; each id starts with its number)
def _long_name(data):
    data["mechanisms"]["m" * 300] = data["mechanisms"].pop("a")


HOSTILE_CASES = [
    ("2 c of 1e308 mm", setting("finger.geometry.c", "1e308 mm"),
     ["finger.geometry.c = '1e308 mm'", "outside the physical bounds of a length (|x| <= 10 m, >= 1 nm where positive)"]),
    ("3 l_x of 1e308 m", setting("finger.geometry.l_x", "1e308 m"),
     ["finger.geometry.l_x = '1e308 m'", "physical bounds"]),
    ("4 p_c at the origin", setting("finger.object.p_c", ["0 mm", "0 mm"]),
     ["finger.object.p_c = ['0 mm', '0 mm']", "must not be the origin"]),
    ("4 l_x of 1e10 m", setting("finger.geometry.l_x", "1e10 m"),
     ["finger.geometry.l_x = '1e10 m'", "physical bounds"]),
    ("5 a billion points", setting("sweep.points", 1_000_000_000),
     ["sweep.points = 1000000000", "at most 10000001"]),
    ("5 10**30 points", setting("sweep.points", 10**30), ["sweep.points = 10000000000", "at most"]),
    ("6 a power chain", setting("finger.geometry.e", "10**10**10 mm"),
     ["finger.geometry.e = '10**10**10 mm'", "no chains"]),
    ("6 a huge exponent", setting("finger.geometry.e", "10**100000 mm"),
     ["finger.geometry.e", "not a number within +-12"]),
    ("9 a 300-character name", _long_name, ["mechanisms.mmmm", "at most 64 characters"]),
    ("11 a QSM step of 1e308 m", setting("qsm.steps", ["1e308 m"]),
     ["qsm.steps[0] = '1e308 m'", "physical bounds"]),
    ("11 a QSM step larger than the sweep", setting("qsm.steps", ["50 mm"]),
     ["qsm.steps[0] = '50 mm'", "larger than the sweep 15..35 mm"]),
    ("a stiffness of 1e300", setting("finger.stiffness.k_1", "1e300 N*mm/rad"),
     ["finger.stiffness.k_1", "at most 1e6 N*m/rad"]),
    ("a NaN length", setting("finger.geometry.e", "nan mm"), ["finger.geometry.e", "not finite"]),
]


@pytest.mark.parametrize("command", ["check", "sweep"])
@pytest.mark.parametrize("case, change, needles", HOSTILE_CASES, ids=[c[0] for c in HOSTILE_CASES])
def test_hostile_config_is_refused_at_once(earlier, tmp_path, command, case, change, needles):
    config = write_config(tmp_path, change)
    args = ["check", config] if command == "check" else \
        ["--overwrite", "sweep", config, "-o", earlier[0]]
    t0 = time.perf_counter()
    result = finger(*args)
    assert time.perf_counter() - t0 < 10
    assert_one_line_error(result, 2, str(config), *needles)
    assert_intact(earlier)


def _alias_bomb() -> str:
    """Nine nested aliases of nine (10^9 leaves once expanded) as the finger."""
    lines = ["l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, 9)]
    return "\n".join(lines) + "\nfinger: *l8\n"


YAML_CASES = [
    ("1 billion laughs", lambda: _alias_bomb() + yaml.safe_dump(
        {k: v for k, v in RAW.items() if k != "finger"}, sort_keys=False),
     ["l1[0]", "a YAML alias (*name) is not allowed"]),
    ("8 50,000 nested lists", lambda: "finger: " + "[" * 50_000 + "\n",
     ["finger[0][0]", "nested deeper than 20 levels"]),
    ("a 5000-digit integer", lambda: PAPER.read_text().replace("points: 201", "points: " + "9" * 5000),
     ["invalid YAML value"]),
    ("a 2 MB config", lambda: PAPER.read_text() + "#" * 2_000_000 + "\n",
     ["larger than 1000000 bytes"]),
]


@pytest.mark.parametrize("case, text, needles", YAML_CASES, ids=[c[0] for c in YAML_CASES])
def test_hostile_yaml_is_refused_at_once(tmp_path, case, text, needles):
    config = tmp_path / "hostile.yaml"
    config.write_text(text())
    t0 = time.perf_counter()
    result = finger("check", config)
    assert time.perf_counter() - t0 < 10
    assert_one_line_error(result, 2, str(config), *needles)


def test_case7_a_power_chain_on_the_command_line(earlier):
    t0 = time.perf_counter()
    result = finger("sweep", PAPER, "-m", "a", "--model", "qsm", "--step", "10**10**10 um",
                    "-o", earlier[0])
    assert time.perf_counter() - t0 < 10
    assert_one_line_error(result, 2, "--step", "'10**10**10 um'", "no chains")
    assert_intact(earlier)


def _console(*args, **kwargs) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("finger")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300, **kwargs)


@pytest.mark.parametrize("c", ["200 mm", "1e308 mm"])
def test_case2_no_numpy_warning_before_the_error(tmp_path, c):
    """A real process: numpy's RuntimeWarning would be printed on stderr (pytest
    would catch it in-process)."""
    config = write_config(tmp_path, setting("finger.geometry.c", c))
    proc = _console("check", config)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Warning" not in proc.stderr, proc.stderr
    assert "finger.geometry.c" in proc.stderr or "four-bar workspace" in proc.stderr


def test_case10_dev_zero_under_a_memory_limit():
    """``ulimit -v 4000000; finger check /dev/zero``: the file is read up to the size
    limit only."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4_000_000 * 1024, 4_000_000 * 1024))

    proc = _console("check", "/dev/zero", preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == "error: /dev/zero: is larger than 1000000 bytes, the limit of a config file\n"
