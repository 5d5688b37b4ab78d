"""Writing a study's files safely: one transaction per run, never over a previous run by accident.

A study writes into an output folder (``outputs/`` by default) through an
``OutputSession``:

* ``claim`` lists the files the study will write and refuses, before anything
  is computed, to replace an existing one unless ``overwrite`` is set (and a
  folder standing where a file goes, always);
* ``stage`` hands out a path for each file inside the run's private staging
  folder ``DIR/.finger-run-PID-XXXX/``; writers write there. ``adopt`` takes a
  file prepared elsewhere in the folder (a design map's pending parts) and
  ``remove`` marks a file the run deletes;
* ``commit`` takes an exclusive lock on the output folder (``flock`` on the
  folder itself, so no lock file is left), removes what killed runs left
  behind, re-reads and merges ``manifest.json``, moves every file in (an
  existing one is first moved aside into the staging folder) and writes the
  manifest last, atomically. If any step fails, every file moved is moved
  back and every file replaced is restored: the folder's files and its
  manifest change together or not at all. Concurrent runs into one folder
  commit one after the other, each merging the manifest the previous left.

Until ``commit``, the folder's earlier files are untouched; if the study fails
or is interrupted (Ctrl-C, SIGTERM, SIGHUP), the session removes its staging
folder and nothing of the run appears. A run killed with SIGKILL leaves its
staging folder or temporary file (``.NAME.tmp-PID``); the next run into the
folder recognises it by name and dead PID and removes it.

``manifest.json`` lists every file of the folder with its kind (ksm, qsm,
error), mechanism, step, row count, the config's SHA-256, the tool version and
the run's measured wall-clock timings. Entries of earlier runs are kept for
files this run does not replace, so one folder can hold several studies.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "finger-manifest/1"
#: Prefix of a run's staging folder inside the output folder.
STAGE_PREFIX = ".finger-run-"
#: Names of what a run leaves while it works, with the PID of the process:
#: temporary files (``.ksm_a.parquet.tmp-123``), staging folders
#: (``.finger-run-123-x1y2``) and the replaced report folders of earlier versions
#: (``.report.old-123``).
_LEFTOVER = re.compile(r"\A\..+\.(?:tmp|old)-(\d+)\Z|\A\.finger-run-(\d+)-[^/]+\Z")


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
    """The manifest of ``folder`` (an empty one if there is none). Raises OutputError
    for a manifest that is not JSON, has no 'files' list or an entry without a file name."""
    path = Path(folder) / MANIFEST
    if not path.exists():
        return {"format": MANIFEST_FORMAT, "files": []}
    hint = "move it away or write elsewhere with -o"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        reason = " ".join(str(exc).split())[:120]
        raise OutputError(f"{path}: not a readable manifest ({reason}); {hint}") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), list):
        raise OutputError(f"{path}: not a finger manifest (no 'files' list); {hint}")
    for i, entry in enumerate(manifest["files"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            shown = json.dumps(entry)[:60] if not isinstance(entry, dict) else \
                json.dumps(entry.get("file"))[:60]
            raise OutputError(f"{path}: files[{i}].file = {shown}: not a file name; {hint}")
    return manifest


# --- the folder lock and what killed runs left -------------------------------
@contextmanager
def folder_lock(folder: Path):
    """Hold an exclusive ``flock`` on ``folder`` itself (blocks until it is free)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def remove_leftovers(folder: Path) -> list[Path]:
    """Remove the temporary files and staging folders of dead processes directly in
    ``folder`` (recognised by ``_LEFTOVER``: name and PID). Returns what was removed."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _LEFTOVER.match(name)
        if not match or _alive(int(match.group(1) or match.group(2))):
            continue
        path = folder / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


# --- the session --------------------------------------------------------------
@dataclass
class _Move:
    """One file of a commit: ``source`` moved onto ``target``, the file there before
    kept at ``aside`` until the commit is done. ``source`` None: a removal."""

    target: Path
    source: Path | None
    aside: Path
    put_aside: bool = False
    moved_in: bool = False


@dataclass
class OutputSession:
    """The files one run writes into ``folder``; use as a context manager.

    ``claim`` the names first, ``stage`` each file and ``add`` its manifest
    entry, then ``commit``. Leaving the ``with`` block without ``commit`` (an
    exception, a signal) removes the staging folder, and the output folder
    itself if this run created it and it is empty. ``study`` is recorded as the
    manifest's ``last_run`` (None keeps the one there). Names may contain '/'
    (``design_map/part-00000.parquet``).
    """

    folder: Path
    overwrite: bool = False
    study: dict | None = field(default_factory=dict)
    _staged: dict = field(default_factory=dict)  # final name -> path of the new file
    _removed: list = field(default_factory=list)  # names this run deletes
    _entries: dict = field(default_factory=dict)  # final name -> manifest entry
    _claimed: set = field(default_factory=set)
    _created: list = field(default_factory=list)
    _stage: Path | None = None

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
        for name in names:
            if (self.folder / name).is_dir():
                raise OutputError(f"{self.folder / name}: a folder stands where this run "
                                  "writes a file; move it away or write elsewhere with -o")
        self._check_free(names)
        self._claimed.update(names)
        _check_writable(self.folder)
        read_manifest(self.folder)  # a broken manifest is reported now, not at the end
        if self.folder.is_dir():
            remove_leftovers(self.folder)

    def _check_free(self, names) -> None:
        taken = [n for n in names if (self.folder / n).exists()]
        if taken and not self.overwrite:
            raise OutputExistsError(self.folder / taken[0], len(taken) - 1)

    def stage(self, name: str) -> Path:
        """A path in the staging folder to write the file ``name`` to (claimed by ``claim``)."""
        if name not in self._claimed:
            raise ValueError(f"{name} was not claimed before staging")
        path = self._staging() / name
        path.parent.mkdir(parents=True, exist_ok=True)
        self._staged[name] = path
        return path

    def stage_folder(self, name: str) -> Path:
        """A folder in the staging folder that replaces the folder ``name`` as a
        whole at commit (``finger report``'s ``report/``); it has no manifest entry."""
        path = self._staging() / name
        path.mkdir(parents=True)
        self._staged[name] = path
        return path

    def adopt(self, name: str, path: Path) -> None:
        """Move ``path`` (a finished file in the output folder's file system) onto
        ``name`` at commit; a failed commit puts it back."""
        self._staged[name] = Path(path)

    def remove(self, name: str) -> None:
        """Delete the file ``name`` of the folder at commit (restored if the commit fails)."""
        self._removed.append(name)

    def _staging(self) -> Path:
        """The run's staging folder, made on first use (the output folder too)."""
        if self._stage is None:
            if not self.folder.exists():
                missing = [self.folder, *[d for d in self.folder.parents if not d.exists()]]
                self.folder.mkdir(parents=True, exist_ok=True)  # a concurrent run may too
                self._created = missing  # deepest first
            self._stage = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-",
                                                dir=self.folder))
        return self._stage

    @property
    def entries(self) -> list[dict]:
        """The manifest entries of this run's files, in the order they were added."""
        return list(self._entries.values())

    def add(self, name: str, entry: dict[str, Any]) -> None:
        """Record the manifest entry of the staged file ``name``."""
        self._entries[name] = {"file": name, **entry}

    def commit(self) -> Path:
        """Move every staged file onto its name and write the manifest, all or
        nothing, under the folder's lock. Returns the manifest's path."""
        stage = self._staging()
        for name, path in self._staged.items():
            if name in self._entries and path.is_file():
                self._entries[name]["bytes"] = path.stat().st_size
                self._entries[name]["sha256"] = file_sha256(path)
        with folder_lock(self.folder):
            remove_leftovers(self.folder)
            self._check_free([n for n in self._staged if n in self._claimed])
            manifest = self._merged_manifest()
            manifest_tmp = stage / MANIFEST
            manifest_tmp.write_bytes((json.dumps(manifest, indent=2) + "\n").encode())
            moves = self._moves(stage)
            try:
                for move in moves:
                    _apply(move)
                os.replace(manifest_tmp, self.folder / MANIFEST)
            except BaseException:
                _undo(moves)
                raise
        self._staged.clear()
        self._created = []  # the folders made hold the run now
        self.discard()
        return self.folder / MANIFEST

    def _moves(self, stage: Path) -> list[_Move]:
        aside = stage / ".replaced"
        moves = [_Move(self.folder / n, p, aside / n) for n, p in self._staged.items()]
        moves += [_Move(self.folder / n, None, aside / n) for n in self._removed]
        return moves

    def discard(self) -> None:
        """Remove the staging folder (and every file in it not committed)."""
        if self._stage is not None:
            shutil.rmtree(self._stage, ignore_errors=True)
            self._stage = None
        self._staged.clear()
        for folder in self._created:  # folders this run made for nothing
            try:
                folder.rmdir()  # only if empty: a concurrent run may be using it
            except OSError:
                break
        self._created = []

    def _merged_manifest(self) -> dict:
        """The folder's manifest with this run's entries replacing those of the same
        files, and without entries of files this run removes or that are gone."""
        old = read_manifest(self.folder)
        ours = set(self._entries) | set(self._removed)
        kept = [e for e in old["files"]
                if e["file"] not in ours and (self.folder / e["file"]).exists()]
        last_run = old.get("last_run") if self.study is None else self.study
        rest = {k: v for k, v in old.items() if k not in ("format", "files", "last_run")}
        return {"format": MANIFEST_FORMAT, **rest, "last_run": last_run,
                "files": kept + list(self._entries.values())}


def _apply(move: _Move) -> None:
    """Put the file at the target aside if there is one, then move the new one in."""
    if move.target.exists() or move.target.is_symlink():
        move.aside.parent.mkdir(parents=True, exist_ok=True)
        os.replace(move.target, move.aside)
        move.put_aside = True
    if move.source is not None:
        move.target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(move.source, move.target)
        move.moved_in = True


def _undo(moves: list[_Move]) -> None:
    """Reverse what ``_apply`` did, newest first: each new file back where it came
    from, each replaced file back in place."""
    for move in reversed(moves):
        try:
            if move.moved_in:
                os.replace(move.target, move.source)
            if move.put_aside:
                os.replace(move.aside, move.target)
        except OSError:  # restore the others; the commit's own error is what is reported
            continue
