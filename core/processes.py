"""Work handed to forked processes: how many the machine gives a command.

A forked child inherits the parent's memory (the run's arrays, the loaded kernels and
modules) without pickling it, so a command can hand it a share of its work cheaply:
``core.datasets`` builds a long recording's messages in two workers, an error study
writes each long run's recording in a child (``ForkedCall``) while it computes and
writes the rest, the report draws its PDF pages and GIF in a child while it draws the
PNG and SVG files. Where fork is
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


class ForkedCall:
    """``fn(*args)`` computed in a forked child while this process goes on: the child
    inherits this process's memory (the arguments are not pickled; the result is).
    ``result`` waits for it and returns what it returned, or raises here what it
    raised; ``stop`` ends it. Fork only where no other thread of this process is
    running: a lock one holds would stay held in the child."""

    def __init__(self, fn, args, failure: str):
        self.failure = failure
        self._receive, send = fork_context().Pipe(duplex=False)
        self._child = fork_context().Process(target=_call_and_send,
                                             args=(fn, args, send, os.getpid()), daemon=True)
        self._child.start()
        send.close()

    def result(self):
        """What the call returned. What it raised is raised here (one that does not
        pickle as a RuntimeError naming it); RuntimeError saying ``failure`` if the
        child ended without an answer (killed, or a result that does not pickle)."""
        try:
            returned, value = self._receive.recv()
        except EOFError:
            returned, value = None, None
        finally:
            self._receive.close()
        self._child.join()
        if returned is False:
            raise value
        joined(self._child, self.failure)
        return value

    @property
    def pid(self) -> int:
        return self._child.pid

    def stop(self) -> None:
        """End the child if it still runs (this process failed or was interrupted)."""
        stopped(self._child)
        self._receive.close()


def _ended_with_parent(parent: int) -> None:
    """Have the kernel send this process SIGTERM when its parent dies (Linux's
    ``PR_SET_PDEATHSIG``; nothing elsewhere): a parent killed with SIGKILL cannot end
    its children itself. A parent already gone by then ends this process at once."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1
    except (AttributeError, OSError):
        return
    if os.getppid() != parent:
        os._exit(1)


def _as_sent(exc: Exception) -> Exception:
    """``exc`` if the parent can unpickle it, else a RuntimeError naming it (an exception
    whose constructor takes other arguments than its message does not unpickle)."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any failure to round-trip
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _call_and_send(fn, args, connection, parent: int) -> None:
    """In the forked child: send (True, ``fn(*args)``), or (False, the exception it raised)."""
    quiet_child()
    _ended_with_parent(parent)
    try:
        try:
            outcome = (True, fn(*args))
        except Exception as exc:  # noqa: BLE001 - raised again by the parent
            outcome = (False, _as_sent(exc))
        connection.send(outcome)
    finally:
        connection.close()
