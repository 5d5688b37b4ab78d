"""Shared fixtures: the paper's designs and a grid of configurations inside the workspace."""
import os
import signal

import numpy as np
import pytest

# A test run started in the background by a non-interactive shell inherits SIGINT
# ignored, and so would every process it starts: the tests that send a real SIGINT
# to a `finger` process need Ctrl-C's default handling there.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The tests run the compiled kernels unless one asks for the other mode (a process keeps
# the mode its first kernel import fixed), and start no background compile that would
# race them for the cache and the cores (core.kernels). Subprocesses inherit both.
os.environ.setdefault("FINGER_KERNELS", "compiled")
os.environ.setdefault("FINGER_BACKGROUND_COMPILE", "0")

from core.model.design import paper_design

MECHANISMS = ("a", "b", "c", "d")


@pytest.fixture(scope="session")
def designs():
    return {m: paper_design(m).as_vector() for m in MECHANISMS}


def configurations(n=6, seed=7):
    """Deterministic (th_p, th_1, rho0, l_q) samples inside the four-bar workspace."""
    rng = np.random.default_rng(seed)
    th_p = rng.uniform(0.6, 1.2, n)
    th_1 = rng.uniform(0.97, 1.77, n)
    rho0 = rng.uniform(0.015, 0.035, n)
    l_q = rng.uniform(0.02, 0.04, n)
    return list(zip(th_p, th_1, rho0, l_q))


# --- changes to a config's data (dicts from YAML), by dotted path ------------
def setting(dotted: str, value):
    """A mutation setting the entry at ``dotted`` (missing parents are created)."""
    def mutate(data):
        *parents, last = dotted.split(".")
        node = data
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return mutate


def deleting(dotted: str):
    """A mutation deleting the entry at ``dotted``."""
    def mutate(data):
        *parents, last = dotted.split(".")
        node = data
        for p in parents:
            node = node[p]
        del node[last]
    return mutate


# --- a real browser ------------------------------------------------------------
@pytest.fixture(scope="session")
def chromium():
    """Path of headless Chromium for the ``browser`` tests; they skip, saying why, without it."""
    from tests.browser import REQUIRE_BROWSER, find_chromium

    path = find_chromium()
    if path is None and os.environ.get(REQUIRE_BROWSER):
        pytest.fail(f"{REQUIRE_BROWSER} is set but Chromium was not found")
    if path is None:
        pytest.skip("Chromium not found: install Debian's `chromium` package (.ci/run does) "
                    "or set FINGER_CHROMIUM to a Chromium binary")
    return path
