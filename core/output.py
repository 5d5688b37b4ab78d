"""Writing a study's files safely: all or nothing, never over a previous run by accident.

A study writes into an output folder (``outputs/`` by default) through an
``OutputSession``:

* ``claim`` lists the files the study will write and refuses, before anything
  is computed, to replace an existing one unless ``overwrite`` is set;
* ``stage`` hands out a temporary name in the same folder (``.name.tmp-PID``)
  for each file; writers write there;
* ``commit`` renames every staged file onto its final name with ``os.replace``
  (atomic on one file system) and then rewrites ``manifest.json``, itself
  staged and renamed. Until ``commit``, the folder's earlier files are
  untouched; if the study fails or is interrupted (Ctrl-C), the session removes
  its temporary files and nothing of the run appears.

``manifest.json`` lists every file of the folder with its kind (ksm, qsm,
error), mechanism, step, row count, the config's SHA-256, the tool version and
the run's measured wall-clock timings. Entries of earlier runs are kept for
files this run does not replace, so one folder can hold several studies.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "finger-manifest/1"


class OutputError(Exception):
    """An output folder or file that cannot be used as asked (invalid input, exit 2)."""


class OutputExistsError(OutputError):
    """A file the run would write exists already and ``overwrite`` was not given."""

    def __init__(self, path: Path, also: int = 0):
        self.path = path
        more = f" (and {also} more)" if also else ""
        super().__init__(f"{path}: exists already{more}, from an earlier run; "
                         "use --overwrite to replace it or -o to write elsewhere")


def _temp_name(path: Path) -> Path:
    """A hidden temporary name next to ``path``, unique to this process."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder."""
    path = Path(path)
    tmp = _temp_name(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _check_writable(folder: Path) -> None:
    """Fail early (OutputError) if ``folder`` cannot be created or written to."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{folder}: cannot create the output folder ({existing} is not a folder)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{folder}: cannot write there (permission denied on {existing})")


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(folder: str | os.PathLike) -> dict:
    """The manifest of ``folder`` (an empty one if there is none). Raises OutputError."""
    path = Path(folder) / MANIFEST
    if not path.exists():
        return {"format": MANIFEST_FORMAT, "files": []}
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OutputError(f"{path}: not a readable manifest ({exc}); "
                          "move it away or write elsewhere with -o") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), list):
        raise OutputError(f"{path}: not a finger manifest (no 'files' list); "
                          "move it away or write elsewhere with -o")
    return manifest


@dataclass
class OutputSession:
    """The files one run writes into ``folder``; use as a context manager.

    ``claim`` the names first, ``stage`` each file and ``add`` its manifest
    entry, then ``commit``. Leaving the ``with`` block without ``commit`` (an
    exception, Ctrl-C) removes every temporary file, and the folder itself if
    this run created it. ``study`` is recorded as the manifest's ``last_run``.
    """

    folder: Path
    overwrite: bool = False
    study: dict = field(default_factory=dict)
    _staged: dict = field(default_factory=dict)  # final name -> temp path
    _entries: dict = field(default_factory=dict)  # final name -> manifest entry
    _claimed: set = field(default_factory=set)
    _created: list = field(default_factory=list)

    def __post_init__(self):
        self.folder = Path(self.folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise OutputError(f"{self.folder}: exists and is not a folder; choose another -o")

    def __enter__(self) -> "OutputSession":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.discard()

    def claim(self, names) -> None:
        """Announce the files this run will write; raise OutputExistsError if any
        exists already (unless ``overwrite``), before any work is done."""
        names = list(names)
        taken = [n for n in names if (self.folder / n).exists()]
        if taken and not self.overwrite:
            raise OutputExistsError(self.folder / taken[0], len(taken) - 1)
        self._claimed.update(names)
        _check_writable(self.folder)
        read_manifest(self.folder)  # a broken manifest is reported now, not at the end

    def stage(self, name: str) -> Path:
        """A temporary path to write the file ``name`` to (claimed by ``claim``)."""
        if name not in self._claimed:
            raise ValueError(f"{name} was not claimed before staging")
        if not self.folder.exists():
            missing = [self.folder, *[d for d in self.folder.parents if not d.exists()]]
            self.folder.mkdir(parents=True)
            self._created = missing  # deepest first
        tmp = _temp_name(self.folder / name)
        self._staged[name] = tmp
        return tmp

    @property
    def entries(self) -> list[dict]:
        """The manifest entries of this run's files, in the order they were added."""
        return list(self._entries.values())

    def add(self, name: str, entry: dict[str, Any]) -> None:
        """Record the manifest entry of the staged file ``name``."""
        self._entries[name] = {"file": name, **entry}

    def commit(self) -> Path:
        """Rename every staged file onto its name, then write the manifest. Returns its path."""
        for name, tmp in self._staged.items():
            self._entries.setdefault(name, {"file": name})
            self._entries[name]["bytes"] = tmp.stat().st_size
            self._entries[name]["sha256"] = file_sha256(tmp)
        manifest = self._merged_manifest()
        for name, tmp in list(self._staged.items()):
            os.replace(tmp, self.folder / name)
            del self._staged[name]
        path = self.folder / MANIFEST
        atomic_write_bytes(path, (json.dumps(manifest, indent=2, sort_keys=False) + "\n").encode())
        return path

    def discard(self) -> None:
        """Remove every temporary file not committed."""
        for tmp in self._staged.values():
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
        self._staged.clear()
        for folder in self._created:  # folders this run made for nothing
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        self._created = []

    def _merged_manifest(self) -> dict:
        """The folder's manifest with this run's entries replacing those of the same files."""
        old = read_manifest(self.folder)
        kept = [e for e in old["files"]
                if isinstance(e, dict) and e.get("file") not in self._entries
                and (self.folder / str(e.get("file"))).exists()]
        return {"format": MANIFEST_FORMAT, **{k: v for k, v in old.items()
                                              if k not in ("format", "files", "last_run")},
                "last_run": self.study, "files": kept + list(self._entries.values())}
