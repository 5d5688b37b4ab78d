"""Work done in a forked child (``core.processes.ForkedCall``) and an error study's long
recordings written that way (``core.study_output.ForkedRecordings``): the child's
result or exception comes back to the parent, the files are those written in the
command's own process, and a failed or interrupted run leaves nothing behind.
"""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import core.datasets
import core.processes
from cli.main import main
from core import study_output
from core.config import load_config
from core.processes import ForkedCall, fork_workers

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
two_cpus = pytest.mark.skipif(fork_workers() < 2, reason="needs fork and two CPUs")


def _disk_full(path, *args, **kwargs):
    Path(path).write_bytes(b"\0" * 4096)
    raise OSError(errno.ENOSPC, "No space left on device", str(path))


# --- ForkedCall ----------------------------------------------------------------
def test_a_forked_call_returns_what_the_child_computed_on_inherited_memory():
    values = np.arange(1_000_000, dtype=np.int64)  # inherited by the fork, not pickled
    assert ForkedCall(np.sum, (values,), failure="summing failed").result() == 499_999_500_000


def test_a_forked_call_raises_what_the_child_raised():
    with pytest.raises(OSError) as info:
        ForkedCall(_disk_full, ("/dev/null",), failure="writing failed").result()
    assert info.value.errno == errno.ENOSPC and info.value.filename == "/dev/null"


class _NamedFailure(Exception):
    def __init__(self, file: str, key: str):
        super().__init__(f"{file}: {key} failed")


def _fails_with_arguments():
    raise _NamedFailure("a.yaml", "sweep.points")


def test_an_exception_that_does_not_unpickle_comes_back_named():
    """Not a TypeError from unpickling it: a RuntimeError naming it (or the exception
    itself where pickling was taught to rebuild exceptions, as dask's tblib does)."""
    with pytest.raises((RuntimeError, _NamedFailure), match=r"a.yaml: sweep.points failed") as info:
        ForkedCall(_fails_with_arguments, (), failure="x").result()
    assert isinstance(info.value, _NamedFailure) or "_NamedFailure" in str(info.value)


def test_a_killed_child_is_an_error_naming_what_failed():
    call = ForkedCall(time.sleep, (60,), failure="sleeping failed in its process")
    os.kill(call.pid, signal.SIGKILL)
    with pytest.raises(RuntimeError, match=r"sleeping failed in its process \(exit code -9"):
        call.result()


def test_stop_ends_a_running_child():
    call = ForkedCall(time.sleep, (60,), failure="sleeping failed")
    call.stop()
    with pytest.raises(ProcessLookupError):
        os.kill(call.pid, 0)  # ended and reaped


# --- an error study's recordings -----------------------------------------------
@pytest.fixture(scope="module")
def paper():
    return load_config(PAPER)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.suffix in (".parquet", ".mcap")}


@pytest.fixture()
def children(monkeypatch):
    """The ForkedCalls started (run names of the recordings their children write), with
    this process counted as running no other thread (the suite's earlier tests may
    leave an idle one, such as dask's, which would keep the study from forking)."""
    monkeypatch.setattr(threading, "active_count", lambda: 1)
    started = []

    class Recorded(ForkedCall):
        def __init__(self, fn, args, failure):
            started.append(args[2].name)
            super().__init__(fn, args, failure)

    monkeypatch.setattr(core.processes, "ForkedCall", Recorded)
    return started


@two_cpus
def test_recordings_written_by_children_are_the_files_written_here(paper, tmp_path, monkeypatch,
                                                                  children):
    """Steps 0.2 mm (101 rows, written here) and 2 um (10,001 rows, in a child); the same
    bytes as with one CPU and as with another thread running (both: nothing forked),
    the provenance (wall times, date) fixed so that whole files compare."""
    monkeypatch.setattr(study_output, "_provenance", lambda config, study, extra: {"study": study})
    steps = [2e-4, 2e-6]
    result = study_output.error_study(paper, tmp_path / "forked", steps=steps)
    assert children == ["qsm_a_2um"]
    assert [r.step for r in result.runs] == steps  # listed as asked, the long one computed first

    release = threading.Event()
    thread = threading.Thread(target=release.wait)
    thread.start()
    monkeypatch.setattr(threading, "active_count", lambda: len(threading.enumerate()))
    try:
        study_output.error_study(paper, tmp_path / "thread", steps=steps)
    finally:
        release.set()
        thread.join()
    monkeypatch.setattr(core.processes, "fork_workers", lambda most=2: 1)
    study_output.error_study(paper, tmp_path / "one_cpu", steps=steps)
    assert children == ["qsm_a_2um"]  # no other child started

    forked = _files(tmp_path / "forked")
    assert sorted(forked) == ["error_a.parquet", "qsm_a_0.2mm.mcap", "qsm_a_0.2mm.parquet",
                              "qsm_a_2um.mcap", "qsm_a_2um.parquet"]
    assert _files(tmp_path / "thread") == forked
    assert _files(tmp_path / "one_cpu") == forked
    entries = json.loads((tmp_path / "forked" / "manifest.json").read_text())["files"]
    assert [e["file"] for e in entries] == [
        "qsm_a_0.2mm.parquet", "qsm_a_0.2mm.mcap", "qsm_a_2um.parquet", "qsm_a_2um.mcap",
        "error_a.parquet"]
    recording = next(e for e in entries if e["file"] == "qsm_a_2um.mcap")
    assert (recording["frames"], recording["stride"]) == (10_001, 1) and recording["write_s"] > 0


@two_cpus
def test_a_recording_that_fails_in_its_child_fails_the_run_and_leaves_nothing(tmp_path, monkeypatch,
                                                                            children):
    monkeypatch.setattr(core.datasets, "write_mcap", _disk_full)  # inherited by the child
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["error-study", str(PAPER), "--steps", "2um", "-o", str(out)],
                                catch_exceptions=False)
    assert children == ["qsm_a_2um"]
    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1 and "No space left on device" in result.stderr
    assert not out.exists()  # made by this run, removed with its staging folder


SLOW_CHILD = """
import os, sys, time
import core.datasets
def slow(path, *args, **kwargs):
    open(path, "wb").write(b"half a recording")
    print("writing", os.getpid(), flush=True)
    time.sleep(60)
core.datasets.write_mcap = slow
from cli.main import main
main(sys.argv[1:])
"""


@two_cpus
@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_an_interrupted_run_ends_its_recording_child_and_leaves_nothing(tmp_path, signum, code):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", SLOW_CHILD, "error-study", str(PAPER),
                             "--steps", "2um", "-o", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    words, pid = proc.stdout.readline().split()
    assert words == "writing" and int(pid) != proc.pid  # the recording is written in a child
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    assert err.endswith("files of this run were not written\n") and err.count("\n") == 1
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid), 0)  # the child went with its parent
    assert not out.exists()


@two_cpus
def test_a_run_killed_with_sigkill_takes_its_recording_child_along(tmp_path):
    """The parent cannot end its children when SIGKILL ends it: the kernel does
    (PR_SET_PDEATHSIG); what the run staged is removed by the next run, as before."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", SLOW_CHILD, "error-study", str(PAPER),
                             "--steps", "2um", "-o", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, pid = proc.stdout.readline().split()
    proc.kill()
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the recording's child outlived its killed parent")
