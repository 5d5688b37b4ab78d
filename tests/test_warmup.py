"""The background compile used by `finger report`: its children run the kernels they name
and exit cleanly, a task already cached starts no child, and a group waited for is the
one waited for, the other's child compiling on."""
import os
import subprocess
import sys
from pathlib import Path

from numba import njit

from core import warmup
from core.warmup import GROUPS, TASKS, group_kernels, is_cached, start_background_compile

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ["paper", "event+corrector"]


def test_children_run_their_kernels_and_fill_the_cache(monkeypatch):
    # Forced to start even on a warm cache (a child then loads instead of compiling:
    # what is tested is that it calls every kernel without error).
    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: False)
    started = start_background_compile(VARIANTS)
    assert len(started.children) == 2  # the machine's two cores
    assert sorted(t for child in started.children for t in child.tasks) == sorted(warmup.tasks_of(GROUPS))
    assert started.children[0].tasks == ["ksm_sweep"]
    for group in GROUPS:
        started.wait(group)
    for child in started.children:
        child.process.wait()
        assert child.process.returncode == 0, child.tasks
    assert all(started.succeeded(group) for group in GROUPS)
    started.finish()  # reaping twice is harmless
    monkeypatch.undo()
    for group in GROUPS:
        assert all(is_cached(k) for k in group_kernels(group, VARIANTS)), group


def test_linkage_children_run_their_kernels(monkeypatch):
    # The generic model's KSM in one child, its QSM and derived columns in the other.
    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: False)
    started = start_background_compile([], groups=("linkage",))
    assert [child.tasks for child in started.children] == [["linkage_ksm"], ["linkage_qsm"]]
    for child in started.children:
        child.process.wait()
    assert started.succeeded("linkage")
    monkeypatch.undo()
    assert all(is_cached(k) for k in group_kernels("linkage", []))


CHILDREN = """
from core.model import jit
jit.choose("compiled")
from core import warmup
started = warmup.start_background_compile([], groups=("linkage",))
for child in started.children:
    child.process.wait()
assert started.succeeded("linkage")
"""

RUN = """
import json
from numba.core import event
from core.model import jit
jit.choose("compiled")
compiled = []

class Recorder(event.Listener):
    def on_start(self, ev):
        fn = ev.data["dispatcher"].py_func
        compiled.append(f"{fn.__module__}.{fn.__qualname__} {ev.data['args']}")

    def on_end(self, ev):
        pass

event.register("numba:compile", Recorder())
from core.linkage_config import load_linkage_config
from core.model.linkage import api, points
cfg = load_linkage_config("configs/paper-linkage.yaml")
cl, grid = cfg.mechanisms["a"], cfg.sweep.grid()[:3]
rows = api.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid)
points.evaluate(cl.linkage, api.qsm_rows(cl.linkage, rows[0], cl.mode_sign, grid), cl.mode_sign)
print(json.dumps([c for c in compiled if c.startswith("core.")]))
from core import warmup
print(json.dumps([f"{stage}: {kernel.__name__}" for stage, kernels in warmup.linkage_compile_plan().items()
                  for kernel, types in kernels
                  if [key[0] for key in kernel._cache._cache_file._load_index()] != [tuple(types)]]))
"""


def test_linkage_children_compile_what_a_run_calls(tmp_path):
    """On an empty cache, the two "linkage" children compile every kernel for the argument
    types its callers pass (``warmup.linkage_compile_plan``): a run of a linkage's config
    loading, KSM, QSM and derived columns afterwards compiles none of the model's kernels,
    and each planned kernel was compiled for its planned types only (a kernel planned
    for other types than its callers pass would hold theirs too)."""
    import json

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    subprocess.run([sys.executable, "-c", CHILDREN], cwd=ROOT, env=env, check=True)
    done = subprocess.run([sys.executable, "-c", RUN], cwd=ROOT, env=env, check=True,
                          capture_output=True, text=True)
    compiled_by_the_run, planned_for_other_types = (json.loads(line) for line in done.stdout.splitlines()[-2:])
    assert compiled_by_the_run == []
    assert planned_for_other_types == []


def test_a_child_waits_for_its_sibling_only_while_the_sibling_runs(monkeypatch):
    """The linkage's QSM child waits for the kinematics its sibling compiles: while the
    sibling runs, until it has exited, and not at all without one (it then compiles
    them itself instead of waiting ``LINKAGE_LOAD_WAIT`` for nothing)."""
    import time

    never_cached = njit(lambda x: x)  # no on-disk cache: ``is_cached`` is False
    monkeypatch.delenv(warmup.SIBLING_ENV, raising=False)
    t0 = time.monotonic()
    assert not warmup.wait_for_sibling(never_cached)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    monkeypatch.setenv(warmup.SIBLING_ENV, str(dead.pid))
    assert not warmup.wait_for_sibling(never_cached)
    assert time.monotonic() - t0 < 1.0
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(1.5)"])
    monkeypatch.setenv(warmup.SIBLING_ENV, str(running.pid))
    t0 = time.monotonic()
    assert not warmup.wait_for_sibling(never_cached, timeout=0.5)  # still running: the timeout
    assert 0.5 <= time.monotonic() - t0 < 1.4
    # Once it exits (a zombie: nobody has reaped it yet), the wait ends, long before 30 s.
    assert not warmup.wait_for_sibling(never_cached, timeout=30.0)
    assert 1.4 <= time.monotonic() - t0 < 3.0
    assert running.wait() == 0


def test_no_child_for_cached_kernels():
    warmup.compile_ksm_kernels()  # in this process: loads them, or compiles and caches them
    warmup.compile_qsm_kernels(VARIANTS)
    for group in GROUPS:
        assert all(is_cached(k) for k in group_kernels(group, VARIANTS)), group
    started = start_background_compile(VARIANTS)
    assert started.children == []
    started.wait("ksm")  # nothing to wait for
    started.finish()


def test_is_cached_is_false_when_it_cannot_tell():
    assert not is_cached(njit(lambda x: x))  # no on-disk cache at all
    assert not is_cached(object())


def _cached_twice(x):
    return 2 * x


def test_is_cached_needs_the_data_file_too():
    # numba writes an entry's index before its data: an index alone is not a cached kernel.
    kernel = njit(cache=True)(_cached_twice)
    assert kernel(2) == 4
    assert is_cached(kernel)
    files = kernel._cache._cache_file
    index = files._load_index()
    data = [Path(files._data_path(name)) for name in index.values()]
    saved = [path.read_bytes() for path in data]
    for path in data:
        path.unlink()
    try:
        assert not is_cached(kernel)
    finally:
        for path, content in zip(data, saved):
            path.write_bytes(content)
    assert is_cached(kernel)


def test_finish_kills_a_child_still_running(monkeypatch):
    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: False)
    started = start_background_compile(["heun"], groups=("qsm",))
    assert [child.tasks for child in started.children] == [["qsm_sweeps", "polish"]]
    started.finish()
    assert started.children[0].process.returncode is not None


def test_waiting_for_one_group_leaves_the_other_compiling(monkeypatch):
    """``compile_groups(wait_for=("ksm",))`` returns once the KSM's kernels are cached,
    with the child compiling the QSM's still running; a later call for the QSM waits
    for that child instead of starting another."""
    cached = set()
    launched = []
    start_process = subprocess.Popen

    def child(args, **kwargs):
        # Stands in for a compiling child: it "caches" its KSM tasks at once; the one
        # with QSM tasks runs until killed or until the test "caches" them.
        tasks = [t for t in TASKS if repr(t) in args[-1]]
        launched.append(tasks)
        for task in tasks:
            if TASKS[task][0] == "ksm":
                cached.update(warmup.task_kernels(task, VARIANTS))
        busy = any(TASKS[t][0] == "qsm" for t in tasks)
        return start_process([sys.executable, "-c", "import time; time.sleep(60)" if busy else "pass"])

    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: dispatcher in cached)
    monkeypatch.setattr(warmup.subprocess, "Popen", child)
    monkeypatch.setattr(warmup, "wait_for_detached", lambda timeout=None: True)
    running = warmup.Warmup()
    monkeypatch.setattr(warmup, "_running", running)
    try:
        warmup.compile_groups(VARIANTS, GROUPS, wait_for=("ksm",))
        assert launched == [["ksm_sweep"], ["stiffness_terms", "qsm_sweeps", "polish"]]
        [compiling] = [child for child in running.children if "qsm_sweeps" in child.tasks]
        assert compiling.process.poll() is None and compiling.tasks[0] == "stiffness_terms"
        # The KSM study's own call: its kernels are cached, nothing starts, nothing waits.
        warmup.compile_groups([], ("ksm",))
        assert len(launched) == 2
        # The error study's call, once the child has cached the QSM's kernels: no new child.
        cached.update(group_kernels("qsm", VARIANTS))
        warmup.compile_groups(list(reversed(VARIANTS)), GROUPS)
        assert len(launched) == 2
    finally:
        running.finish()
    assert all(child.process.returncode is not None for child in running.children)
