"""finger: quasi-static modelling of a 2-DOF compliant underactuated finger.

Reproduces Quennouelle & Gosselin (2011). ``core`` holds the library
(configuration, model, studies); ``cli`` the ``finger`` command.
"""


def __getattr__(name: str):
    """``__version__``, read from the installed metadata on first use (most commands
    never ask)."""
    if name != "__version__":
        raise AttributeError(f"module 'core' has no attribute {name!r}")
    global __version__
    __version__ = installed_version("finger") or "0.1.0"  # 0.1.0: a source tree not installed
    return __version__


def installed_version(distribution: str) -> str | None:
    """The version of an installed ``distribution`` (None if it is not installed), from
    the name of its ``<name>-<version>.dist-info`` folder on ``sys.path`` (the wheel
    layout), without importing the package or ``importlib.metadata``, which imports
    email, zipfile and csv (about 25 ms, a tenth of a small command). A distribution
    installed another way (an egg, a zip) is asked of ``importlib.metadata``."""
    import os
    import sys

    prefix = distribution.replace("-", "_").lower() + "-"
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if name.endswith(".dist-info") and name.lower().startswith(prefix):
                return name[len(prefix):-len(".dist-info")]
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return None


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a writable folder keyed by the model's sources
    (``core.numba_cache``), before anything imports numba."""
    from core import numba_cache

    numba_cache.set_cache_dir()


_numba_cache_dir()
