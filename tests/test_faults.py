"""Faults around a run's outputs, with real processes and real signals where the
case needs them: every run is one transaction (all of its files and the manifest
change together, or nothing does), concurrent runs into one folder all end up in
its manifest, SIGTERM and SIGHUP end a run like Ctrl-C, what a SIGKILL leaves is
cleaned by the next run, and numba finds a cache folder it can write.

The cases are those of the project's fault table (issue 12); each test names its case.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from core import design_map as dm

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def finger(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones included) -> SHA-256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_consistent(folder: Path) -> dict:
    """The manifest lists exactly the folder's data files, each with its true SHA-256
    and size, and nothing temporary is left. Returns the manifest."""
    manifest = json.loads((folder / "manifest.json").read_text())
    listed = {e["file"]: e for e in manifest["files"]}
    for name, entry in listed.items():
        path = folder / name
        assert path.is_file(), name
        assert entry["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest(), name
        assert entry["bytes"] == path.stat().st_size, name
    present = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}
    assert present - {"manifest.json"} == set(listed), present ^ set(listed)
    assert not [p for p in folder.rglob(".*")], list(folder.rglob(".*"))
    return manifest


def one_line(result_or_stderr) -> str:
    err = getattr(result_or_stderr, "stderr", result_or_stderr)
    assert err.count("\n") == 1 and err.endswith("\n") and "Traceback" not in err, err
    return err


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """configs/paper.yaml with sweep.points: 21 (base.yaml of the fault table)."""
    data = yaml.safe_load(PAPER.read_text())
    data["sweep"]["points"] = 21
    path = tmp_path_factory.mktemp("base") / "base.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture()
def earlier(base, tmp_path) -> tuple[Path, dict]:
    """A folder holding a complete earlier run (KSM of mechanism a, 21 points)."""
    out = tmp_path / "out"
    assert finger("sweep", base, "-m", "a", "-o", out).exit_code == 0
    return out, snapshot(out)


def config_with(tmp_path: Path, base: Path, **sweep) -> Path:
    data = yaml.safe_load(base.read_text())
    data["sweep"].update(sweep)
    path = tmp_path / "other.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# --- the manifest and the files in the way (cases 12, 13) --------------------
def test_case12_manifest_entry_without_a_file_name_is_refused_before_work(earlier, base):
    out, _ = earlier
    (out / "manifest.json").write_text('{"files":[{"file":{"a":1}}]}')
    before = snapshot(out)
    result = finger("--overwrite", "sweep", base, "-m", "a", "-o", out)
    assert result.exit_code == 2
    assert "manifest.json: files[0].file = {\"a\": 1}: not a file name" in one_line(result)
    assert snapshot(out) == before


def test_case13_a_folder_where_a_file_goes_is_refused_before_work(earlier, base):
    out, _ = earlier
    (out / "ksm_a.mcap").unlink()
    (out / "ksm_a.mcap").mkdir()
    before = snapshot(out)
    result = finger("--overwrite", "sweep", base, "-m", "a", "-o", out)
    assert result.exit_code == 2
    assert "ksm_a.mcap: a folder stands where this run writes a file" in one_line(result)
    assert snapshot(out) == before and (out / "ksm_a.mcap").is_dir()


# --- failures in the middle of the commit (cases 14, 15) ---------------------
def rerun_fails_and_changes_nothing(earlier, base, tmp_path, monkeypatch, words: str) -> None:
    """With the faults patched in, an --overwrite run of a 31-point config into the
    earlier folder exits 1 with ``words`` on one line and leaves every byte as it was."""
    out, before = earlier
    result = finger("--overwrite", "sweep", config_with(tmp_path, base, points=31), "-m", "a",
                    "-o", out)
    monkeypatch.undo()
    assert result.exit_code == 1
    assert words in one_line(result)
    assert snapshot(out) == before  # the 21-point parquet, mcap and manifest, all three
    assert_consistent(out)


def chattr(flag: str, path: Path) -> bool:
    return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0


def test_case14_an_immutable_file_leaves_the_old_run_whole(earlier, base, tmp_path, monkeypatch):
    """The real case: ``chattr +i DIR/ksm_a.mcap`` (needs CAP_LINUX_IMMUTABLE and a file
    system that supports it)."""
    out, _ = earlier
    if not chattr("+i", out / "ksm_a.mcap"):
        pytest.skip("chattr +i is not available here (the simulated test below runs)")
    try:
        rerun_fails_and_changes_nothing(earlier, base, tmp_path, monkeypatch,
                                        "Operation not permitted")
    finally:
        chattr("-i", out / "ksm_a.mcap")


def test_case14_a_file_that_cannot_be_replaced_leaves_the_old_run_whole(earlier, base,
                                                                         tmp_path, monkeypatch):
    """The same without chattr: the immutable mcap is simulated by os.replace refusing
    (EPERM) to move it or anything onto it."""
    import core.output

    out, _ = earlier
    real = os.replace

    def immutable(src, dst):  # an immutable file can be neither renamed nor replaced
        if out / "ksm_a.mcap" in (Path(src), Path(dst)):
            raise PermissionError(errno.EPERM, "Operation not permitted", str(dst))
        return real(src, dst)

    monkeypatch.setattr(core.output.os, "replace", immutable)
    rerun_fails_and_changes_nothing(earlier, base, tmp_path, monkeypatch, "Operation not permitted")


@pytest.mark.parametrize("where", ["mcap", "manifest"])
def test_case15_disk_full_changes_nothing(earlier, base, tmp_path, monkeypatch, where):
    """A small tmpfs is not available: the disk fills (ENOSPC) after 4 kB of the
    MCAP recording, or while the manifest is written."""
    import core.datasets
    import core.output

    def disk_full(path, *args, **kwargs):
        Path(path).write_bytes(b"\0" * 4096)
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    if where == "mcap":
        monkeypatch.setattr(core.datasets, "write_mcap", disk_full)
    else:
        real = Path.write_bytes

        def manifest_full(self, data):
            if self.name == "manifest.json":
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
            return real(self, data)

        monkeypatch.setattr(core.output.Path, "write_bytes", manifest_full)
    rerun_fails_and_changes_nothing(earlier, base, tmp_path, monkeypatch, "No space left on device")


def test_a_failed_commit_half_way_restores_every_file(earlier, base, tmp_path, monkeypatch):
    """The second of two moves fails after the first replaced ksm_a.parquet: the old
    parquet comes back and the new one goes away."""
    import core.output

    out, _ = earlier
    real, calls = os.replace, []

    def second_fails(src, dst):  # the new mcap cannot be moved in (the old one is aside)
        calls.append(dst)
        if Path(dst) == out / "ksm_a.mcap" and ".replaced" not in str(src):
            raise OSError(errno.EIO, "Input/output error", str(dst))
        return real(src, dst)

    monkeypatch.setattr(core.output.os, "replace", second_fails)
    rerun_fails_and_changes_nothing(earlier, base, tmp_path, monkeypatch, "Input/output error")
    assert len(calls) > 3  # parquet aside and in, mcap aside, then the failure


# --- signals (case 16) -------------------------------------------------------
SLOW_WRITER = """
import sys, time
import core.datasets
def slow(path, *args, **kwargs):
    open(path, "wb").write(b"half a recording")
    print("writing", flush=True)
    time.sleep(60)
core.datasets.write_mcap = slow
from cli.main import main
main(sys.argv[1:])
"""


def start_slow_run(*args) -> subprocess.Popen:
    """``finger ARGS`` in a process whose MCAP writer stops half-way; returns once
    the half-written file exists."""
    proc = subprocess.Popen([sys.executable, "-c", SLOW_WRITER, *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "writing\n", proc.stderr.read()
    return proc


@pytest.mark.parametrize("signum, code, words", [
    (signal.SIGTERM, 143, "terminated by SIGTERM"),
    (signal.SIGHUP, 129, "terminated by SIGHUP"),
    (signal.SIGINT, 130, "interrupted"),
])
def test_case16_sigterm_and_sighup_end_a_run_like_ctrl_c(earlier, base, signum, code, words):
    out, before = earlier
    proc = start_slow_run("--overwrite", "sweep", base, "-m", "a", "--model", "qsm",
                          "--step", "0.2mm", "-o", out)
    assert [p.name for p in out.glob(".finger-run-*")]  # the run's staging folder exists
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    assert err == f"error: {words}; files of this run were not written\n"
    assert snapshot(out) == before  # no temporary file left


def test_case16_what_a_sigkill_leaves_is_removed_by_the_next_run(earlier, base):
    out, before = earlier
    proc = start_slow_run("--overwrite", "sweep", base, "-m", "a", "--model", "qsm",
                          "--step", "0.2mm", "-o", out)
    proc.kill()
    proc.communicate(timeout=300)
    left = [p.name for p in out.glob(".finger-run-*")]
    assert left and all(f"-{proc.pid}-" in name for name in left)
    stray = out / f".ksm_a.parquet.tmp-{proc.pid}"  # a temporary file of a dead process
    stray.write_bytes(b"half")
    alive = out / f".ksm_a.parquet.tmp-{os.getpid()}"  # and one of a live process: kept
    alive.write_bytes(b"in use")
    result = finger("sweep", base, "-m", "b", "-o", out)
    assert result.exit_code == 0, result.output
    assert not list(out.glob(".finger-run-*")) and not stray.exists() and alive.exists()
    alive.unlink()
    assert_consistent(out)


# --- concurrent runs (cases 19, 20) -------------------------------------------
def test_case19_runs_started_together_into_a_new_folder_all_commit(base, tmp_path):
    out = tmp_path / "new" / "folder"
    procs = [subprocess.Popen([sys.executable, "-m", "cli.main", "sweep", str(base), "-m", m,
                               "-o", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for m in "abcd"]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    manifest = assert_consistent(out)
    assert sorted(e["file"] for e in manifest["files"]) == sorted(
        f"ksm_{m}.{ext}" for m in "abcd" for ext in ("mcap", "parquet"))


SLOW_COMMIT = """
import os, sys, time
import core.output
real = os.replace
def slow(src, dst):
    if str(dst).endswith(".parquet"):
        print("renaming", flush=True)
        time.sleep(2)
    return real(src, dst)
core.output.os.replace = slow
from cli.main import main
main(sys.argv[1:])
"""


def test_case20_a_run_slowed_at_its_rename_and_another_both_land_in_the_manifest(earlier, base):
    out, _ = earlier
    slow = subprocess.Popen([sys.executable, "-c", SLOW_COMMIT, "sweep", str(base), "-m", "b",
                             "-o", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert slow.stdout.readline() == "renaming\n"  # it holds the folder's lock now
    fast = subprocess.run([sys.executable, "-m", "cli.main", "sweep", str(base), "-m", "c",
                           "-o", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    _, err = slow.communicate(timeout=300)
    assert slow.returncode == 0 and fast.returncode == 0, (err, fast.stderr)
    manifest = assert_consistent(out)
    assert sorted(e["file"] for e in manifest["files"]) == sorted(
        f"ksm_{m}.{ext}" for m in "abc" for ext in ("mcap", "parquet"))


def test_a_file_claimed_by_a_concurrent_run_is_not_overwritten(earlier, base, monkeypatch):
    """Two runs of the same files without --overwrite: the one committing second
    finds the other's files and stops (exit 2) instead of replacing them."""
    import core.output

    out, _ = earlier
    real, started, others = core.output.OutputSession.commit, [], []

    def meanwhile(session):
        if not started:  # the first commit: the other run commits the same files first
            started.append(session)
            others.append(finger("sweep", base, "-m", "b", "-o", out))
        return real(session)

    monkeypatch.setattr(core.output.OutputSession, "commit", meanwhile)
    result = finger("sweep", base, "-m", "b", "-o", out)
    monkeypatch.undo()
    assert others[0].exit_code == 0
    assert result.exit_code == 2 and "ksm_b.parquet: exists already" in one_line(result)
    assert_consistent(out)


# --- the report is one transaction too ---------------------------------------
def test_a_failed_report_keeps_the_previous_report(tmp_path, monkeypatch):
    import core.report.build as build

    out = tmp_path / "out"
    page = out / "report" / "index.html"
    page.parent.mkdir(parents=True)
    page.write_text("the previous report")

    def broken(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(build, "gather", lambda *a, **k: object())
    monkeypatch.setattr(build, "run_checks", lambda data: None)
    monkeypatch.setattr(build, "make_figures", broken)
    with pytest.raises(OSError):
        build.build_report(PAPER, out)
    assert page.read_text() == "the previous report"
    assert sorted(p.name for p in out.iterdir()) == ["report"]


# --- design maps (cases 17, 18) -----------------------------------------------
VARY_A = ("k_p=0.1:1 N*mm/rad:4", "k_1=1:2 N*mm/rad:3")
VARY_B = ("k_p=0.2:1 N*mm/rad:3", "k_1=1:2 N*mm/rad:3")


def test_case17_an_interrupted_overwrite_of_a_map_leaves_the_old_map_whole(base, tmp_path):
    """A complete map, then another grid with --overwrite interrupted by a real SIGINT
    after two of its chunks: the old parts and the manifest stay as they were; the
    two chunks wait in the pending folder and the same command resumes from them."""
    out = tmp_path / "out"
    args = ["design-map", str(base), "-m", "c", "--serial", "--no-figure", "--chunk-size", "2",
            "-o", str(out)]
    assert finger(*args, "--vary", VARY_A[0], "--vary", VARY_A[1]).exit_code == 0
    before = snapshot(out)
    assert len(list((out / dm.SUBDIR).glob("part-*"))) == 6
    code = """
import os, signal, sys
import core.design_map as dm
real, written = dm.write_part, []
def part_then_sigint(*args):
    path = real(*args)
    written.append(path)
    if len(written) == 2:
        os.kill(os.getpid(), signal.SIGINT)
    return path
dm.write_part = part_then_sigint
from cli.main import main
main(sys.argv[1:])
"""
    other = ["--overwrite", *args, "--vary", VARY_B[0], "--vary", VARY_B[1]]
    proc = subprocess.run([sys.executable, "-c", code, *other], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 130, proc.stderr
    assert "interrupted: 2 of 5 chunks are computed" in one_line(proc.stderr)
    committed = {k: v for k, v in snapshot(out).items() if not k.startswith(dm.PENDING)}
    assert committed == before
    assert len(list((out / dm.PENDING).glob("part-*"))) == 2
    result = finger(*other)
    assert result.exit_code == 0 and "2 reused" in result.output
    manifest = assert_consistent(out)
    assert len(manifest["files"]) == 5 and not (out / dm.PENDING).exists()


def test_case18_a_grid_beyond_the_limits_is_refused_at_once(base, tmp_path):
    t0 = time.perf_counter()
    result = finger("design-map", base, "--vary", "k_p=0.1:1 N*mm/rad:1000000000", "--serial",
                    "-o", tmp_path)
    assert result.exit_code == 2 and f"at most {dm.MAX_DESIGNS}" in one_line(result)
    result = finger("design-map", base, "--vary", "k_p=0.1:1 N*mm/rad:1000",
                    "--vary", "k_1=1:2 N*mm/rad:1001", "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and "1001000 designs" in one_line(result)
    result = finger("design-map", base, "--vary", "k_p=0.1:1 N*mm/rad:200000",
                    "--chunk-size", "1", "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and f"at most {dm.MAX_CHUNKS}" in one_line(result)
    assert time.perf_counter() - t0 < 10 and not list(tmp_path.iterdir())


# --- numba's cache (case 21) ---------------------------------------------------
def test_case21_an_unwritable_cache_falls_back_to_a_private_folder(tmp_path, monkeypatch):
    """The home folder is a regular file, so nothing can be created under it (even
    by root, unlike a permission bit)."""
    from core import numba_cache

    home = tmp_path / "home"
    home.write_text("not a folder")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(numba_cache, "NOTE", None)
    monkeypatch.setattr(numba_cache.tempfile, "tempdir", str(tmp_path))
    numba_cache.set_cache_dir()
    folder = Path(os.environ["NUMBA_CACHE_DIR"])
    assert folder.parent == tmp_path / f"finger-numba-{os.getuid()}"
    assert folder.is_dir() and (folder.parent.stat().st_mode & 0o777) == 0o700
    assert "is not writable" in numba_cache.NOTE and str(folder) in numba_cache.NOTE
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "given"))  # a writable one is kept
    numba_cache.set_cache_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "given")


@pytest.mark.skipif(os.geteuid() != 0 or not Path("/usr/bin/setpriv").exists(),
                    reason="needs root to become the unprivileged user nobody")
def test_case21_as_nobody_with_an_unwritable_home_the_kernels_compile():
    """The real case: user nobody (no write access to the source's __pycache__, home
    /nonexistent) imports the model and runs a cached kernel; -v prints the note."""
    code = ("import os, core; from core.model.qg2011 import diagonal_length; "
            "print(os.environ['NUMBA_CACHE_DIR'])")
    tmp = Path(tempfile.mkdtemp(dir="/tmp"))  # pytest's tmp_path is closed to other users
    tmp.chmod(0o777)
    env = {"PATH": os.environ["PATH"], "HOME": "/nonexistent", "TMPDIR": str(tmp)}
    cmd = ["/usr/bin/setpriv", "--reuid=nobody", "--regid=nogroup", "--clear-groups",
           sys.executable]
    try:
        probe = subprocess.run([*cmd, "-c", "import core"], cwd=ROOT, env=env, capture_output=True)
        if probe.returncode != 0:
            pytest.skip(f"nobody cannot run this interpreter: {probe.stderr[-200:]!r}")
        proc = subprocess.run([*cmd, "-c", code], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip().startswith(str(tmp / "finger-numba-"))
        note = subprocess.run([*cmd, "-m", "cli.main", "-v", "check", "/nonexistent.yaml"],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert note.returncode == 2
        assert note.stderr.startswith("numba cache: ") and "is not writable" in note.stderr
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- names (cases 22, 23) -------------------------------------------------------
def test_case22_steps_with_the_same_file_name_are_refused_before_work(base, tmp_path):
    result = finger("sweep", base, "-m", "a", "--model", "qsm", "--step", "0.2mm,0.20000001mm",
                    "-o", tmp_path / "out")
    assert result.exit_code == 2
    assert "would both be written as qsm_a_0.2mm.parquet" in one_line(result)
    result = finger("error-study", base, "--steps", "20um,20um", "-o", tmp_path / "out")
    assert result.exit_code == 2 and "qsm_a_20um.parquet" in one_line(result)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("where", ["global", "command"])
def test_case23_an_empty_output_folder_is_refused(base, tmp_path, monkeypatch, where):
    monkeypatch.chdir(tmp_path)
    args = ["-o", "", "sweep", base, "-m", "a"] if where == "global" else \
        ["sweep", base, "-m", "a", "-o", ""]
    result = finger(*args)
    assert result.exit_code == 2 and "the output folder is empty" in one_line(result)
    assert not list(tmp_path.iterdir())


def test_cache_folder_follows_every_model_source(tmp_path):
    """The numba cache folder is keyed by every source of core/model, its linkage
    subpackage included: an edit there must not reuse kernels compiled against the old."""
    from core.numba_cache import MODEL, sources_digest

    (tmp_path / "linkage").mkdir()
    (tmp_path / "ksm.py").write_text("x = 1\n")
    (tmp_path / "linkage" / "arrays.py").write_text("y = 1\n")
    before = sources_digest(tmp_path)
    (tmp_path / "linkage" / "arrays.py").write_text("y = 2\n")
    assert sources_digest(tmp_path) != before
    assert (MODEL / "linkage" / "arrays.py").is_file()  # the real layout has that subpackage
