"""The background compile used by `finger report`: its children run the kernels they name
and exit cleanly, and a group already cached starts no child."""
from numba import njit

from core import warmup
from core.warmup import GROUPS, group_kernels, is_cached, start_background_compile

VARIANTS = ["paper", "event+corrector"]


def test_children_run_their_kernels_and_fill_the_cache(monkeypatch):
    # Forced to start even on a warm cache (a child then loads instead of compiling:
    # what is tested is that it calls every kernel without error).
    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: False)
    started = start_background_compile(VARIANTS)
    assert set(started.children) == set(GROUPS)
    for group in GROUPS:
        started.wait(group)
        assert started.children[group].returncode == 0, group
    started.finish()  # reaping twice is harmless
    monkeypatch.undo()
    for group in GROUPS:
        assert all(is_cached(k) for k in group_kernels(group, VARIANTS)), group


def test_no_child_for_cached_kernels():
    warmup.compile_ksm_kernels()  # in this process: loads them, or compiles and caches them
    warmup.compile_qsm_kernels(VARIANTS)
    for group in GROUPS:
        assert all(is_cached(k) for k in group_kernels(group, VARIANTS)), group
    started = start_background_compile(VARIANTS)
    assert started.children == {}
    started.wait("ksm")  # nothing to wait for
    started.finish()


def test_is_cached_is_false_when_it_cannot_tell():
    assert not is_cached(njit(lambda x: x))  # no on-disk cache at all
    assert not is_cached(object())


def test_finish_kills_a_child_still_running(monkeypatch):
    monkeypatch.setattr(warmup, "is_cached", lambda dispatcher: False)
    started = start_background_compile(["heun"], groups=("qsm",))
    started.finish()
    assert started.children["qsm"].returncode is not None
