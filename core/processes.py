"""Work handed to forked processes: how many the machine gives a command.

A forked child inherits the parent's memory (the run's arrays, the loaded kernels and
modules) without pickling it, so a command can hand it a share of its work cheaply:
``core.datasets`` builds a long recording's messages in two workers, the report draws
its PDF pages and GIF in a child while it draws the PNG and SVG files. Where fork is
not available (or one CPU is), the work runs in the command's own process.
"""
from __future__ import annotations

import multiprocessing
import os


def fork_workers(most: int = 2) -> int:
    """How many processes may share a command's work: the CPUs this process may use,
    at most ``most``; 1 where the system cannot fork."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(most, cpus))


def fork_context():
    """The multiprocessing context whose processes are forked from this one."""
    return multiprocessing.get_context("fork")


def quiet_child() -> None:
    """Signal handling of a forked worker: SIGTERM ends it at once (its parent ends it
    that way when the parent fails or is interrupted), and SIGINT, which the terminal
    sends the whole process group, is left to the parent, which cleans up and ends it.
    The command's own handlers, inherited by the fork, would raise in it instead."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_DFL)


def joined(child, failure: str) -> None:
    """Wait for a forked ``multiprocessing`` child; if it failed, RuntimeError saying
    ``failure`` (what failed, "... failed in its process"), its exit code, and that its
    traceback (printed by the child on stderr) is above."""
    child.join()
    if child.exitcode != 0:
        raise RuntimeError(f"{failure} (exit code {child.exitcode}; its traceback is above)")


def stopped(child) -> None:
    """End a forked child that is still running (this process failed or was interrupted)."""
    if child is not None and child.is_alive():
        child.terminate()
        child.join()
