"""Cold starts: the first run of a command on an empty numba cache, and what it compiles.

Each command runs once as a fresh process of the installed venv with an empty
``NUMBA_CACHE_DIR``, kernels in the default mode (``--kernels auto``,
``core.kernels``). ``bench/compile_trace/sitecustomize.py`` records every
numba compilation of that process and of the children it starts: the
"compiling" rows are the CPU seconds spent compiling, summed over the processes
(two compile at once on two cores, so they can exceed the wall time), and
those of the process that compiled most, which is what a command waits for at
the least when its children compile at once on free cores (load-insensitive,
unlike the wall time).
A run that went uncompiled starts, as it ends, a background compile for the
next run; after the first command, its seconds are a row of their own (the
benchmark waits for it; the other commands run with it turned off).

    python -m bench.bench_compile             # the rows
    python -m bench.bench_compile --kernels   # compile seconds per kernel (docs/performance.md)
"""
from __future__ import annotations

import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import Row

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "configs" / "paper.yaml")
THREE = str(ROOT / "configs" / "three-phalanx.yaml")
TRACE = ROOT / "bench" / "compile_trace"
#: command label -> (finger arguments, target wall time [s] on an empty cache or None)
COMMANDS = {
    "finger sweep configs/paper.yaml -m a": (["sweep", PAPER, "-m", "a"], 10.0),
    "finger check configs/paper.yaml": (["check", PAPER], 10.0),
    "finger sweep configs/paper.yaml -m a --model qsm --step 20um": (
        ["sweep", PAPER, "-m", "a", "--model", "qsm", "--step", "20um"], 10.0),
    "finger sweep configs/paper.yaml -m a --model qsm (0.2 mm .. 0.2 um)": (
        ["sweep", PAPER, "-m", "a", "--model", "qsm"], None),
    "finger report": (["report"], 40.0),
    "finger sweep configs/three-phalanx.yaml": (["sweep", THREE], None),
}
#: The same finger's KSM and QSM, first run compiled on an empty cache, through the generic
#: linkage model and through the closed forms: label -> finger arguments (target: the
#: generic path compiles no longer than the closed forms).
PAPER_LINKAGE = str(ROOT / "configs" / "paper-linkage.yaml")
LINKAGE_PAIR = {
    "finger sweep configs/paper-linkage.yaml -m a --model qsm --step 20um": (
        ["sweep", PAPER_LINKAGE, "-m", "a", "--model", "qsm", "--step", "20um"]),
    "finger sweep configs/paper.yaml -m a --model qsm --step 20um": (
        ["sweep", PAPER, "-m", "a", "--model", "qsm", "--step", "20um"]),
}


def _compile_seconds(records) -> tuple[float, dict]:
    """(CPU seconds spent compiling, summed over processes; kernel -> its own CPU
    seconds) from the trace records: a kernel's own seconds exclude those of the
    kernels compiled inside its compilation. CPU time, so that the figures depend
    less on what else the machine runs than wall times would."""
    total, own, _ = _compile_seconds_by_process(records)
    return total, own


def _compile_seconds_by_process(records) -> tuple[float, dict, dict]:
    """``_compile_seconds``, and process id -> its CPU seconds spent compiling."""
    by_pid = collections.defaultdict(list)
    for r in records:
        by_pid[r["pid"]].append(r)
    total, own, per_process = 0.0, collections.Counter(), {}
    for pid, recs in by_pid.items():
        before = total
        recs.sort(key=lambda r: (r["start"], -r["end"]))
        stack = []
        for r in recs:
            r["inner"] = 0.0
            while stack and stack[-1]["end"] <= r["start"]:
                stack.pop()
            if stack:
                stack[-1]["inner"] += r["cpu"]
            else:
                total += r["cpu"]
            stack.append(r)
        per_process[pid] = total - before
        for r in recs:
            name = r["kernel"]
            name = "(numba's own overloads)" if name.startswith("numba.") else name.removeprefix("core.model.")
            own[name] += r["cpu"] - r["inner"]
    return total, dict(own), per_process


def cold_run(args, tmp: Path, background: bool = True, kernels: str = "auto") -> dict:
    """``finger ARGS`` with empty caches: wall time [s], compile seconds (foreground
    process and its children; the background compile it leaves, separately) and the
    seconds per kernel."""
    cache, out, trace = tmp / "numba", tmp / "out", tmp / "trace.jsonl"
    for path in (cache, out):
        shutil.rmtree(path, ignore_errors=True)
    trace.unlink(missing_ok=True)
    cache.mkdir(parents=True)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "FINGER_COMPILE_TRACE": str(trace), "PYTHONPATH": os.pathsep.join([str(TRACE), str(ROOT)])}
    env["FINGER_KERNELS"] = kernels
    env["FINGER_BACKGROUND_COMPILE"] = "1" if background else "0"
    cmd = [sys.executable, "-c", "import sys; from cli.main import main; sys.argv[0] = 'finger'; main()",
           "-q", "-o", str(out), *args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"finger {' '.join(args)} failed: {proc.stderr.strip()[-400:]}")
    # A detached background compile (a session of its own) appends to the same trace after
    # the command exits: wait for its lock, then tell its records by their session.
    t1 = time.perf_counter()
    _wait_for_lock(cache)
    background = time.perf_counter() - t1
    records = [json.loads(line) for line in trace.read_text().splitlines()] if trace.exists() else []
    ours = os.getsid(0)
    compiled, kernels, per_process = _compile_seconds_by_process([r for r in records if r["sid"] == ours])
    bg_compiled, bg_kernels = _compile_seconds([r for r in records if r["sid"] != ours])
    return {"wall": wall, "compiled": compiled, "kernels": kernels,
            "longest_process": max(per_process.values(), default=0.0), "background_wall": background,
            "background_compiled": bg_compiled, "background_kernels": bg_kernels}


def _wait_for_lock(cache: Path) -> None:
    """Until no background compile holds the cache's lock (``core.warmup``)."""
    import fcntl

    from core.warmup import LOCK_NAME

    time.sleep(1.0)  # the detached child takes the lock once started
    lock = cache / LOCK_NAME
    if not lock.exists():
        return
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_SH)


def run(commands=None) -> list[Row]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-compile-") as tmp:
        for k, (label, (args, target)) in enumerate(COMMANDS.items()):
            if commands is not None and label not in commands:
                continue
            r = cold_run(args, Path(tmp), background=k == 0)  # one background compile is enough
            rows.append(Row(f"first `{label}`, empty numba cache [s]", r["wall"], target, None, None))
            rows.append(Row(f"  compiling, CPU seconds summed over its processes [s]", r["compiled"], None, None, None))
            if r["compiled"]:
                rows.append(Row("  compiling, CPU seconds of the process that compiled most [s]",
                                r["longest_process"], None, None, None))
            if r["background_compiled"]:
                rows.append(Row("  then compiling in the background for the next run, wall [s] "
                                f"(CPU {r['background_compiled']:.0f} s summed)",
                                r["background_wall"], None, None, None))
        if commands is None:
            rows += linkage_pair_rows(Path(tmp))
    return rows


def linkage_pair_rows(tmp: Path) -> list[Row]:
    """``LINKAGE_PAIR``: the generic path's first compiled run against the closed forms'
    (wall time, and CPU seconds compiling, the ratio generic / closed in both)."""
    generic, closed = (cold_run(args, tmp, background=False, kernels="compiled")
                       for args in LINKAGE_PAIR.values())
    label = next(iter(LINKAGE_PAIR))
    return [Row(f"first `finger --kernels compiled {label.removeprefix('finger ')}`, empty numba cache [s] "
                "(baseline: the same run of configs/paper.yaml; ratio = generic / closed)",
                generic["wall"], "<= baseline", closed["wall"], generic["wall"] / closed["wall"]),
            Row("  compiling, CPU seconds summed over its processes [s] (baseline: configs/paper.yaml's)",
                generic["compiled"], "<= baseline", closed["compiled"], generic["compiled"] / closed["compiled"])]


#: The commands whose compilation the per-kernel table shows (between them, the kernels of the
#: closed forms and of the generic model that a report and a QSM run compile).
TABLE_COMMANDS = ("finger report", "finger sweep configs/paper-linkage.yaml -m a --model qsm --step 20um")


def kernel_table(results: dict | None = None, min_seconds: float = 0.5) -> str:
    """Markdown: CPU seconds compiling each kernel, per cold command run compiled
    (``docs/performance.md``),
    kernels under ``min_seconds`` everywhere summed in one row; ``results``: label ->
    ``cold_run`` result (default: run ``TABLE_COMMANDS`` now)."""
    if results is None:
        with tempfile.TemporaryDirectory(prefix="bench-compile-") as tmp:
            args = {**{label: a for label, (a, _) in COMMANDS.items()}, **LINKAGE_PAIR}
            results = {label: cold_run(args[label], Path(tmp), background=False, kernels="compiled")
                       for label in TABLE_COMMANDS}
    per_command = {}
    for label, r in results.items():
        own = collections.Counter(r["kernels"])
        own.update(r["background_kernels"])
        per_command[label] = dict(own)
    names = sorted({k for d in per_command.values() for k in d},
                   key=lambda k: -max(d.get(k, 0.0) for d in per_command.values()))
    lines = ["| kernel | " + " | ".join(f"`{c}` [s]" for c in per_command) + " |",
             "|---|" + "---:|" * len(per_command)]
    small = [k for k in names if max(d.get(k, 0.0) for d in per_command.values()) < min_seconds]
    for name in names:
        if name not in small:
            cells = [f"{d[name]:.2f}" if name in d else "-" for d in per_command.values()]
            lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    if small:
        lines.append(f"| {len(small)} kernels under {min_seconds:g} s each | "
                     + " | ".join(f"{sum(d.get(k, 0.0) for k in small):.2f}" for d in per_command.values()) + " |")
    lines.append("| **total** | " + " | ".join(f"**{sum(d.values()):.1f}**" for d in per_command.values())
                 + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    if "--kernels" in sys.argv:
        print(kernel_table())
    else:
        from bench.__main__ import print_table

        t0 = time.perf_counter()
        from bench import machine
        print_table([("cold starts (bench/bench_compile.py)", run())], machine(), time.perf_counter() - t0)
