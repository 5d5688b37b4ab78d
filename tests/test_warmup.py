"""The background compile used by `finger report` runs the kernels it names and exits cleanly."""
import os
from pathlib import Path

from core.warmup import finish, start_background_compile


def test_background_compile_fills_the_shared_cache():
    child = start_background_compile(["paper", "event+corrector"])
    assert child is not None
    assert child.wait(timeout=600) == 0
    finish(child)  # reaping twice is harmless
    cache = Path(os.environ["NUMBA_CACHE_DIR"])
    names = {f.name.split(".")[0] for f in cache.rglob("*.nbi")}
    assert "qsm_variants" in names and "qsm" in names


def test_finish_kills_a_child_still_running():
    child = start_background_compile(["heun"])
    finish(child)
    assert child.returncode is not None
