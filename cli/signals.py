"""SIGTERM and SIGHUP end a run the way Ctrl-C (SIGINT) does.

Python turns SIGINT into ``KeyboardInterrupt``, which unwinds the run: every
``with`` block closes, so the output session removes its staging folder and
nothing of the run appears. ``ending_signals`` makes SIGTERM (``kill``, a batch
system's time limit) and SIGHUP (a closed terminal) raise ``Terminated``, a
``KeyboardInterrupt`` too, so they unwind the same way instead of killing the
process where it stands. The exit code is 128 + the signal's number, as a
shell reports a process killed by it: 130 (SIGINT), 143 (SIGTERM), 129 (SIGHUP).
"""
from __future__ import annotations

import signal
from contextlib import contextmanager

ENDING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """The run received ``signum`` (SIGTERM or SIGHUP)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum, frame):
    raise Terminated(signum)


@contextmanager
def ending_signals():
    """SIGTERM and SIGHUP raise ``Terminated`` inside the block (main thread only:
    elsewhere Python cannot install a handler, and the defaults stay)."""
    previous = {}
    for signum in ENDING_SIGNALS:
        try:
            previous[signum] = signal.signal(signum, _raise_terminated)
        except ValueError:  # not the main thread
            pass
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def interrupt_signal(exc: KeyboardInterrupt) -> int:
    """The signal that ended the run: SIGINT for a plain KeyboardInterrupt."""
    return getattr(exc, "signum", signal.SIGINT)


def interrupt_exit_code(exc: KeyboardInterrupt) -> int:
    """128 + the signal's number (130, 143, 129)."""
    return 128 + int(interrupt_signal(exc))


def interruption(exc: KeyboardInterrupt) -> str:
    """'interrupted' (SIGINT) or 'terminated by SIGTERM' / 'by SIGHUP', for messages."""
    signum = interrupt_signal(exc)
    if signum == signal.SIGINT:
        return "interrupted"
    return f"terminated by {signal.Signals(signum).name}"
