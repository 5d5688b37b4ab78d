"""finger: quasi-static modelling of a 2-DOF compliant underactuated finger.

Reproduces Quennouelle & Gosselin (2011). ``core`` holds the library
(configuration, model, studies); ``cli`` the ``finger`` command.
"""


def __getattr__(name: str):
    """``__version__``, read from the installed metadata on first use (importing
    ``importlib.metadata`` is not free, and most commands never ask)."""
    if name != "__version__":
        raise AttributeError(f"module 'core' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    global __version__
    try:
        __version__ = version("finger")
    except PackageNotFoundError:  # running from a source tree that is not installed
        __version__ = "0.1.0"
    return __version__


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a writable folder keyed by the model's sources
    (``core.numba_cache``), before anything imports numba."""
    from core import numba_cache

    numba_cache.set_cache_dir()


_numba_cache_dir()
