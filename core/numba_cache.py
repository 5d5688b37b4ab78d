"""numba's cache folder: keyed by the model's sources, and one that can be written.

The model's kernels are compiled with ``cache=True``. numba checks only the
source file of each cached function, so editing one model file would leave
callers in other files running stale machine code: the folder is keyed by a
hash of all of ``core/model/*.py`` (``~/.cache/finger/numba/<hash>``), so any
change recompiles everything once. An explicit NUMBA_CACHE_DIR is respected.

Where that folder cannot be written (a user whose home is not writable, with
the package in a read-only prefix, where numba's own fallbacks beside the
source and in ``~/.cache/numba`` fail too), importing the model would fail
with "no locator available". ``NUMBA_CACHE_DIR`` then points at a private
folder of this user in the temporary folder instead, and ``NOTE`` says so (the
CLI prints it with ``-v``). This module must not import numba: numba reads
NUMBA_CACHE_DIR once, when it is imported.
"""
from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from pathlib import Path

MODEL = Path(__file__).resolve().with_name("model")

#: Why the cache went to a temporary folder, or None when it did not.
NOTE: str | None = None


def writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (made if missing), as numba tests it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def sources_digest(model: Path = MODEL) -> str:
    """A short hash of the model's source files, its subpackages' too (paths and bytes):
    numba checks only the file of each kernel, not those of the kernels it calls."""
    digest = hashlib.sha256()
    for source in sorted(model.rglob("*.py")):
        digest.update(source.relative_to(model).as_posix().encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:16]


def default_folder(digest: str) -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "finger" / "numba" / digest


def private_folder() -> Path:
    """``$TMPDIR/finger-numba-UID``, owned by this user and closed to others
    (a new ``mkdtemp`` folder if that name is taken by anything else)."""
    folder = Path(tempfile.gettempdir()) / f"finger-numba-{os.getuid()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        info = folder.lstat()
        if (stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid()
                and not info.st_mode & 0o077 and writable(folder)):
            return folder
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="finger-numba-"))


def set_cache_dir() -> None:
    """Set NUMBA_CACHE_DIR (see the module docstring); record ``NOTE`` on a fallback."""
    global NOTE
    given = os.environ.get("NUMBA_CACHE_DIR")
    digest = sources_digest()
    try:
        folder = Path(given) if given else default_folder(digest)
    except RuntimeError:  # no home folder to expand '~' to
        folder = None
    if folder is not None and writable(folder):
        os.environ["NUMBA_CACHE_DIR"] = str(folder)
        return
    fallback = private_folder() / digest
    fallback.mkdir(exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(fallback)
    NOTE = f"numba cache: {folder or 'no home folder'} is not writable; compiled kernels go to {fallback}"
