"""finger: quasi-static modelling of a 2-DOF compliant underactuated finger.

Reproduces Quennouelle & Gosselin (2011). ``core`` holds the library
(configuration, model, studies); ``cli`` the ``finger`` command.
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("finger")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a folder keyed by the model's sources.

    numba checks only the source file of each cached function, so editing one
    model file would leave callers in other files running stale machine code.
    Keying the folder by a hash of all of ``core/model/*.py`` makes any change
    recompile everything once. An explicit NUMBA_CACHE_DIR is respected.
    """
    import hashlib
    import os
    from pathlib import Path

    if "NUMBA_CACHE_DIR" in os.environ:
        return
    model = Path(__file__).with_name("model")
    digest = hashlib.sha256()
    for source in sorted(model.glob("*.py")):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    os.environ["NUMBA_CACHE_DIR"] = str(base / "finger" / "numba" / digest.hexdigest()[:16])


_numba_cache_dir()
