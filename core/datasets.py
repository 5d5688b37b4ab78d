"""The files a study writes: Parquet tables and MCAP recordings of each run.

Parquet (pyarrow): one row per sweep point, the columns of ``COLUMNS`` in SI
units. Each field's metadata holds its ``unit`` and ``description``; the
schema metadata holds the resolved config (``finger.config``, YAML), the
provenance (``finger.provenance``, JSON: tool version, config SHA-256, run,
measured wall-clock timings) and, for a KSM run, its design diagnostics
(``finger.diagnostics``, JSON: ``core.diagnostics.Diagnostics.as_dict``).
Tables are built column-wise from numpy arrays. Summaries of an error study:
``ERROR_COLUMNS`` (the paper's QSM, one row per step) and ``VARIANT_COLUMNS``
(the QSM variants, one row per step and variant; ``variant_records`` reads
one back with its measured wall times from the provenance).

MCAP (the ``mcap`` package), JSON-encoded messages with JSON-schema channels:

* ``/finger/state`` (``finger.State``): the row of the Parquet table;
* ``/finger/stiffness`` (``finger.Stiffness``): K_psi, K_l, K_rho, K_Et, K_En
  (Eqs. 23-25, Sect. 3.2.5), their sum K_M [N*m/rad] and T [rad/m];
* ``/finger/scene`` (``foxglove.SceneUpdate``): the finger's links, joints,
  contact points and object points (``core.model.layout``), to replay in
  Foxglove's 3D panel;
* a metadata record ``finger`` (resolved config + provenance, and the design
  diagnostics of a KSM run) and the config file as an attachment.

Log time is ``step_index * period`` with ``period`` chosen so that a run
replays in ``REPLAY_SECONDS``: it depends on the row count only, never on the
wall clock, so one config gives the same bytes apart from the provenance.
Runs of more than ``MAX_FRAMES`` rows are decimated on the MCAP channels (every
k-th row, plus every contact event and the last row); the Parquet table
always holds every row, and the recording's metadata states k.
"""
from __future__ import annotations

import base64
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# --- columns -----------------------------------------------------------------
_F, _I8, _I32, _I64, _B = pa.float64(), pa.int8(), pa.int32(), pa.int64(), pa.bool_()
_S = pa.string()

#: Every column of a run's table: name -> (arrow type, unit, description), in order.
COLUMNS: dict[str, tuple[pa.DataType, str, str]] = {
    "step_index": (_I64, "1", "row number in the run, from 0 (MCAP log time derives from it)"),
    "rho0": (_F, "m", "commanded actuator length rho0"),
    "rho": (_F, "m", "actual actuator length rho, Eq. (14)"),
    "theta_p": (_F, "rad", "angle th_p of the first phalanx (generalized coordinate)"),
    "theta_1": (_F, "rad", "four-bar input angle th_1 (generalized coordinate)"),
    "theta_2": (_F, "rad", "four-bar angle th_2, Eq. (12)"),
    "theta_3": (_F, "rad", "four-bar angle th_3, Eq. (12)"),
    "theta_4": (_F, "rad", "four-bar angle th_4, Eq. (12)"),
    "theta_q": (_F, "rad", "angle of the second phalanx relative to the first, th_2 + phi - pi"),
    "theta_qc": (_F, "rad", "th_q at which the second contact is reached, th_qc(th_p) (reading R4, docs/reading.md)"),
    "contact_state": (_I8, "1", "contact state of Sect. 3.3.1: 0 none, 1 first contact (p), 2 both"),
    "contact_p": (_B, "1", "contact p (first phalanx) established"),
    "contact_q": (_B, "1", "contact q (second phalanx) established"),
    "is_event": (_B, "1", "row inserted at a located contact event (exact KSM, QSM variants with event)"),
    "l_q": (_F, "m", "distance of contact q from joint th_q, frozen at the second contact (0 before)"),
    "x_p": (_F, "m", "contact point on the first phalanx, x, Eq. (16)"),
    "y_p": (_F, "m", "contact point on the first phalanx, y, Eq. (16)"),
    "x_q": (_F, "m", "contact point on the second phalanx, x, Eq. (16)"),
    "y_q": (_F, "m", "contact point on the second phalanx, y, Eq. (16)"),
    "f_tp": (_F, "N", "tangential object force at p in the first phalanx's frame, Eqs. (17, 19)"),
    "f_np": (_F, "N", "normal object force at p (negative = compressive), Eqs. (17, 19)"),
    "f_tq": (_F, "N", "tangential object force at q in the second phalanx's frame, Eqs. (17, 19)"),
    "f_nq": (_F, "N", "normal object force at q (negative = compressive), Eqs. (17, 19)"),
    "margin_p": (_F, "N", "ejection margin at p: -f_np from Eq. (22); < 0 means the contact is lost; NaN before contact p"),
    "margin_q": (_F, "N", "ejection margin at q: -f_nq from Eq. (22); < 0 means the contact is lost; NaN before contact q"),
    "tau_rho": (_F, "N", "actuator force k_rho (rho - rho0)"),
    "event_p": (_F, "rad", "first-contact event function th_p - th_pc (contact where it crosses 0)"),
    "event_q": (_F, "rad", "second-contact event function th_q - th_qc(th_p)"),
    "S_p": (_F, "N*m", "static residual S, th_p component, Eq. (21)"),
    "S_1": (_F, "N*m", "static residual S, th_1 component, Eq. (21)"),
    "residual_norm": (_F, "N*m", "|S|_inf reported by Newton (KSM); 0 for QSM rows"),
    "newton_iterations": (_I32, "1", "Newton iterations spent on this row (KSM; QSM variants with "
                                     "corrector: the corrector's); 0 for the paper's QSM"),
    "K_M_pp": (_F, "N*m/rad", "generalized stiffness K_M, (th_p, th_p) entry, Sect. 3.2.6"),
    "K_M_p1": (_F, "N*m/rad", "generalized stiffness K_M, (th_p, th_1) entry"),
    "K_M_11": (_F, "N*m/rad", "generalized stiffness K_M, (th_1, th_1) entry"),
    "T_p": (_F, "rad/m", "transmission T = d th_p / d rho0 = (K_M^-1 k_rho H^T)_p"),
    "T_1": (_F, "rad/m", "transmission T = d th_1 / d rho0"),
}

#: Extra columns of a QSM run: the exact KSM at the same rho0 and the discrepancy.
REFERENCE_COLUMNS: dict[str, tuple[pa.DataType, str, str]] = {
    "ksm_theta_p": (_F, "rad", "th_p of the exact KSM (contact events located) at this rho0"),
    "ksm_theta_1": (_F, "rad", "th_1 of the exact KSM at this rho0"),
    "ksm_theta_q": (_F, "rad", "th_q of the exact KSM at this rho0"),
    "ksm_rho": (_F, "m", "rho of the exact KSM at this rho0"),
    "ksm_contact_state": (_I8, "1", "contact state of the exact KSM at this rho0"),
    "err_theta_p": (_F, "rad", "discrepancy th_p(QSM) - th_p(KSM) (Fig. 6 plots its absolute value)"),
    "err_theta_q": (_F, "rad", "discrepancy th_q(QSM) - th_q(KSM)"),
    "err_rho": (_F, "m", "discrepancy rho(QSM) - rho(KSM)"),
}

#: Columns of an error study's summary table, one row per QSM step.
ERROR_COLUMNS: dict[str, tuple[pa.DataType, str, str]] = {
    "step": (_F, "m", "QSM increment of rho0"),
    "points": (_I64, "1", "rho0 points of the run (steps + 1)"),
    "qsm_iterations": (_I64, "1", "QSM iterations (explicit steps) of the run"),
    "ksm_newton_iterations": (_I64, "1", "Newton iterations of the exact KSM reference at every QSM point"),
    "max_abs_err_theta_p": (_F, "rad", "max over the run of |th_p(QSM) - th_p(KSM)|"),
    "final_abs_err_theta_p": (_F, "rad", "|th_p(QSM) - th_p(KSM)| at the last rho0"),
    "max_abs_err_theta_q": (_F, "rad", "max over the run of |th_q(QSM) - th_q(KSM)|"),
    "final_abs_err_theta_q": (_F, "rad", "|th_q(QSM) - th_q(KSM)| at the last rho0"),
    "max_abs_err_rho": (_F, "m", "max over the run of |rho(QSM) - rho(KSM)|"),
    "final_abs_err_rho": (_F, "m", "|rho(QSM) - rho(KSM)| at the last rho0"),
    "rho0_at_max_err_theta_p": (_F, "m", "rho0 where |th_p(QSM) - th_p(KSM)| is largest"),
}

#: Columns of an error study's variant summary, one row per (QSM step, variant), from the
#: records of ``core.variant_study.run_variant_error_study`` (same names and units, its
#: ``RECORD_UNITS``). The measured wall times are provenance: see ``variant_records``.
VARIANT_COLUMNS: dict[str, tuple[pa.DataType, str, str]] = {
    "variant": (_S, "", "QSM variant (core.model.api_variants.VARIANTS); paper = the paper's algorithm"),
    "step_m": (_F, "m", "QSM increment of rho0"),
    "steps": (_I64, "1", "QSM steps of the run (grid points - 1)"),
    "rows": (_I64, "1", "rows of the run, located contact events included"),
    "events": (_I64, "1", "contact events located inside a step (variants with event) and written as rows"),
    "max_error_theta_p_rad": (_F, "rad", "max over the grid rows of |th_p(QSM) - th_p(KSM)|, exact KSM"),
    "max_error_rho0_m": (_F, "m", "rho0 where |th_p(QSM) - th_p(KSM)| is largest"),
    "end_error_theta_p_rad": (_F, "rad", "|th_p(QSM) - th_p(KSM)| at the last rho0"),
    "max_error_theta_q_rad": (_F, "rad", "max over the grid rows of |th_q(QSM) - th_q(KSM)|"),
    "end_error_theta_q_rad": (_F, "rad", "|th_q(QSM) - th_q(KSM)| at the last rho0"),
    "newton_iterations": (_I64, "1", "corrector Newton iterations of the run (0 without corrector)"),
    "reference_error_theta_p_rad": (_F, "rad", "the exact KSM reference's own th_p error on this grid "
                                               "(against 3 more Newton iterations at each row)"),
    "fitted_order_theta_p": (_F, "1", "observed order: least-squares slope of log max th_p error against "
                                      "log step over this variant's steps, errors above 1e-8 rad only; "
                                      "NaN when fewer than two remain"),
}

#: The numpy type of each Arrow type of these tables.
NUMPY_TYPES = {_F: np.float64, _I8: np.int8, _I32: np.int32, _I64: np.int64, _B: np.bool_}

CONFIG_KEY, PROVENANCE_KEY = b"finger.config", b"finger.provenance"
DIAGNOSTICS_KEY = b"finger.diagnostics"


def run_columns(sweep, reference=None) -> dict[str, np.ndarray]:
    """The table of one run as ``COLUMNS`` (and, with ``reference``, ``REFERENCE_COLUMNS``).

    ``sweep`` and ``reference`` are ``core.model.api.Sweep``; ``reference`` is the
    exact KSM at the same rho0 points (grid rows only), same length as ``sweep``.
    """
    c = sweep.columns
    n = len(sweep)
    state = c["contact_state"].astype(np.int8)
    cols = {"step_index": np.arange(n, dtype=np.int64)}
    for name in COLUMNS:
        if name == "step_index":
            continue
        if name == "contact_p":
            cols[name] = state >= 1
        elif name == "contact_q":
            cols[name] = state >= 2
        elif name == "contact_state":
            cols[name] = state
        else:
            cols[name] = np.asarray(c[name]).astype(NUMPY_TYPES[COLUMNS[name][0]], copy=False)
    if reference is not None:
        r = reference.columns
        if len(reference) != n or not np.array_equal(r["rho0"], c["rho0"]):
            raise ValueError("the KSM reference is not on the run's rho0 points")
        cols.update(ksm_theta_p=r["theta_p"], ksm_theta_1=r["theta_1"], ksm_theta_q=r["theta_q"],
                    ksm_rho=r["rho"], ksm_contact_state=r["contact_state"].astype(np.int8),
                    err_theta_p=c["theta_p"] - r["theta_p"], err_theta_q=c["theta_q"] - r["theta_q"],
                    err_rho=c["rho"] - r["rho"])
    return cols


#: Rows of a run written at a time (one Parquet row group): a long run's table is never
#: held whole, only its sweep rows. A part's columns (the run's, its derived ones and its
#: reference's) are about 140 floats a row, so the part size sets the writing's memory.
CHUNK_ROWS = 16_384


class RowColumns(Mapping):
    """The named columns of sweep rows (``core.model.api.Sweep.columns``): the row
    columns as views of ``rows``, the derived ones (``core.model.points.evaluate``,
    row by row) computed on first use. A Sweep holding these instead of its derived
    columns is 8 floats a row; ``sweep_part`` evaluates only the part being written."""

    def __init__(self, rows: np.ndarray, p: np.ndarray, derived: np.ndarray | None = None):
        self.rows, self.p, self._derived = np.ascontiguousarray(rows), p, derived

    def __iter__(self):
        from core.model.api import COLUMN_UNITS
        return iter(COLUMN_UNITS)

    def __len__(self):
        from core.model.api import COLUMN_UNITS
        return len(COLUMN_UNITS)

    def __getitem__(self, name: str) -> np.ndarray:
        from core.model.api import ROW_COLUMNS
        from core.model.points import DERIVED_COLUMNS, evaluate

        if name in ROW_COLUMNS:
            return self.rows[:, list(ROW_COLUMNS).index(name)]
        if name not in DERIVED_COLUMNS:
            raise KeyError(name)
        if self._derived is None:
            self._derived = evaluate(self.rows, self.p)
        return self._derived[:, list(DERIVED_COLUMNS).index(name)]

    def part(self, which) -> "RowColumns":
        """The columns of the rows ``which`` (a slice or indices); derived ones already
        computed are kept, the others are computed for these rows only."""
        derived = None if self._derived is None else self._derived[which]
        return RowColumns(self.rows[which], self.p, derived)


def lazy_sweep(kind: str, p: np.ndarray, rows: np.ndarray):
    """A ``core.model.api.Sweep`` of ``rows`` whose derived columns are computed on use."""
    from core.model.api import Sweep
    return Sweep(kind, p, rows, RowColumns(rows, p))


def reference_sweep(p: np.ndarray, rows: np.ndarray, derived: np.ndarray | None = None):
    """A KSM reference (``core.model.api.Sweep`` of ``rows``) with only the columns
    ``run_columns`` reads of one: the row columns, rho and theta_q
    (``core.model.points.actuator_and_distal``, the values ``evaluate`` gives; ``derived``
    when they are computed already)."""
    from core.model.api import ROW_COLUMNS, Sweep
    from core.model.points import REFERENCE_DERIVED, actuator_and_distal

    rows = np.ascontiguousarray(rows)
    columns = {name: rows[:, i] for i, name in enumerate(ROW_COLUMNS)}
    if derived is None:
        derived = actuator_and_distal(rows, p)
    columns.update({name: derived[:, i] for i, name in enumerate(REFERENCE_DERIVED)})
    return Sweep("ksm", p, rows, columns)


def sweep_part(sweep, which):
    """The rows ``which`` (a slice or indices) of a Sweep, as a Sweep."""
    from core.model.api import Sweep

    if isinstance(sweep.columns, RowColumns):
        columns = sweep.columns.part(which)
        return Sweep(sweep.kind, sweep.design, columns.rows, columns)
    return Sweep(sweep.kind, sweep.design, sweep.rows[which],
                 {k: np.asarray(v)[which] for k, v in sweep.columns.items()})


def run_column_chunks(sweep, reference=None, rows: int | None = None):
    """``run_columns`` of consecutive parts of at most ``rows`` (default CHUNK_ROWS)
    rows, in order."""
    rows = rows or CHUNK_ROWS
    for start in range(0, len(sweep), rows):
        part = slice(start, min(start + rows, len(sweep)))
        cols = run_columns(sweep_part(sweep, part),
                           None if reference is None else sweep_part(reference, part))
        cols["step_index"] += start
        yield cols


# --- Parquet -----------------------------------------------------------------
def _spec(name: str):
    for table in (COLUMNS, REFERENCE_COLUMNS, ERROR_COLUMNS, VARIANT_COLUMNS):
        if name in table:
            return table[name]
    raise KeyError(f"column {name!r} is not documented in core.datasets")


def schema_metadata(config_yaml: str, provenance: dict, diagnostics: dict | None = None) -> dict:
    """A table's schema metadata: the resolved config, the provenance and (if given) the
    design diagnostics."""
    meta = {CONFIG_KEY: config_yaml.encode(),
            PROVENANCE_KEY: json.dumps(provenance, sort_keys=True).encode()}
    if diagnostics is not None:
        meta[DIAGNOSTICS_KEY] = json.dumps(diagnostics, sort_keys=True).encode()
    return meta


def arrow_table(columns: dict[str, np.ndarray], *, config_yaml: str = "", provenance: dict | None = None,
                diagnostics: dict | None = None, metadata: dict | None = None) -> pa.Table:
    """An Arrow table of ``columns`` with units in the field metadata and the
    resolved config, provenance and (if given) design diagnostics in the schema
    metadata (``schema_metadata``), or the schema metadata ``metadata``."""
    described = {name: (values, *_spec(name)) for name, values in columns.items()}
    return described_table(described, config_yaml=config_yaml, provenance=provenance,
                           diagnostics=diagnostics, metadata=metadata)


def described_table(columns: dict, *, config_yaml: str = "", provenance: dict | None = None,
                    diagnostics: dict | None = None, metadata: dict | None = None) -> pa.Table:
    """``arrow_table`` for columns that carry their own description:
    name -> (values, Arrow type, unit, description)."""
    fields, arrays = [], []
    for name, (values, dtype, unit, description) in columns.items():
        fields.append(pa.field(name, dtype, nullable=False,
                               metadata={b"unit": unit.encode(), b"description": description.encode()}))
        arrays.append(arrow_array(values, dtype))
    meta = schema_metadata(config_yaml, provenance, diagnostics) if metadata is None else metadata
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=meta))


def arrow_array(values, dtype: pa.DataType) -> pa.Array:
    """``values`` as an Arrow array of ``dtype``, made from numpy buffers (``pa.array``
    imports pandas to inspect a numpy array). Raises TypeError for a lossy conversion."""
    values = np.asarray(values)
    n = len(values)
    if pa.types.is_string(dtype):
        data = [str(v).encode() for v in values.tolist()]
        offsets = np.zeros(n + 1, dtype=np.int32)
        np.cumsum([len(d) for d in data], out=offsets[1:])
        return pa.Array.from_buffers(dtype, n, [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))])
    if pa.types.is_boolean(dtype):
        bits = np.packbits(values.astype(bool), bitorder="little")
        return pa.Array.from_buffers(dtype, n, [None, pa.py_buffer(bits)])
    if dtype not in NUMPY_TYPES:
        return pa.array(values, type=dtype)
    converted = np.ascontiguousarray(values, dtype=NUMPY_TYPES[dtype])
    if values.dtype.kind == "f" and converted.dtype.kind != "f" \
            and not np.array_equal(converted, values):
        raise TypeError(f"values are not {dtype}: {values[:3]!r}...")
    return pa.Array.from_buffers(dtype, n, [None, pa.py_buffer(converted)])


def write_parquet(path: str | Path, columns: dict[str, np.ndarray], *, config_yaml: str,
                  provenance: dict, diagnostics: dict | None = None) -> int:
    """Write ``columns`` as a Parquet file at ``path``; returns the row count.
    ``diagnostics`` (JSON-able) goes to the schema metadata key ``finger.diagnostics``."""
    return write_parquet_chunks(path, [columns], config_yaml=config_yaml,
                                provenance=provenance, diagnostics=diagnostics)


def write_parquet_chunks(path: str | Path, chunks, *, config_yaml: str, provenance,
                         diagnostics: dict | None = None) -> int:
    """``write_parquet`` of a table given as consecutive parts (dicts of the same columns),
    one row group each, so that only one part is in memory at a time; returns the row count.
    ``provenance``: a dict, or a function returning it once every part is written (what
    is known only then, such as the wall time of a run computed part by part)."""
    late = callable(provenance)

    def metadata() -> dict:
        return schema_metadata(config_yaml, provenance() if late else provenance, diagnostics)

    # Known now, the metadata goes with the parts; known at the end, into the file then.
    fixed = {} if late else metadata()
    tables = (arrow_table(columns, metadata=fixed) for columns in chunks)
    return write_tables(path, tables, metadata if late else None)


def write_tables(path: str | Path, tables, final_metadata=None) -> int:
    """Write Arrow ``tables`` (the same schema, consecutive parts of one table) as one
    Parquet file at ``path``, a row group each, zstd; returns the row count.
    ``final_metadata``: a function called once every table is written, returning the
    file's schema metadata (in place of the tables' own).

    Each part is encoded and compressed in a thread while the next part is made (pyarrow
    releases the GIL there), so a long run's writing overlaps the computing of its
    columns; the parts are written one at a time, in order, so the file is the same."""
    writer, rows, writing = None, 0, None
    try:
        for table in tables:
            if writer is None:
                # Plain encoding: a float column of distinct values would try a dictionary
                # in every row group before falling back, which costs more than the write.
                # The Arrow schema (the field units) is stored at the end with the metadata.
                writer = pq.ParquetWriter(str(path), table.schema, compression="zstd",
                                          use_dictionary=False, store_schema=final_metadata is None)
                schema = table.schema
            if writing is not None:
                writing.result()
            writing = _ThreadCall(writer.write_table, table)  # held before it starts
            writing.start()
            rows += table.num_rows
        if writing is not None:
            writing.result()
        if writer is not None and final_metadata is not None:
            meta = final_metadata()
            arrow_schema = base64.b64encode(schema.with_metadata(meta).serialize().to_pybytes())
            writer.add_key_value_metadata({**meta, b"ARROW:schema": arrow_schema})
    finally:
        if writing is not None:
            writing.abandon()
        if writer is not None:
            writer.close()
    return rows


class _ThreadCall:
    """``fn(*args)`` in a thread of its own, once ``start`` is called; ``result`` waits
    for it and raises what it raised; ``abandon`` is for a caller that stops early.

    A signal (Ctrl-C, SIGTERM) raises in the caller's thread at any point, also inside
    ``start`` once the thread exists: the caller holds the call before it starts, and
    ``abandon`` cancels it if ``fn`` has not begun, else waits for it to end, so that a
    file is never closed while the thread still writes into it. The wait is on an
    event the thread sets, not ``Thread.join``, which an interrupted join can leave
    counting the thread as ended in Python 3.11."""

    def __init__(self, fn, *args):
        import threading

        self._fn, self._args = fn, args
        self._error: BaseException | None = None
        self._lock = threading.Lock()
        self._began = self._cancelled = False
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self):
        with self._lock:
            if self._cancelled:
                return
            self._began = True
        try:
            self._fn(*self._args)
        except BaseException as exc:  # re-raised in the caller's thread by ``result``
            self._error = exc
        finally:
            self._done.set()

    def abandon(self) -> None:
        """Cancel the call if ``fn`` has not begun, else wait for it to return."""
        with self._lock:
            if not self._began:
                self._cancelled = True
                return
        self._done.wait()

    def result(self) -> None:
        """Wait for ``fn`` (started) to return; raise what it raised."""
        self._done.wait()
        if self._error is not None:
            error, self._error = self._error, None
            raise error


def parquet_units(path: str | Path) -> dict[str, str]:
    """Column name -> unit, from a Parquet file's field metadata."""
    schema = pq.read_schema(str(path))
    return {f.name: f.metadata[b"unit"].decode() for f in schema}


def parquet_metadata(path: str | Path) -> tuple[str, dict]:
    """(resolved config YAML, provenance dict) stored in a Parquet file's schema."""
    meta = pq.read_schema(str(path)).metadata
    return meta[CONFIG_KEY].decode(), json.loads(meta[PROVENANCE_KEY])


def parquet_diagnostics(path: str | Path) -> dict | None:
    """The design diagnostics stored in a Parquet file's schema (KSM runs), or None."""
    meta = pq.read_schema(str(path)).metadata or {}
    return json.loads(meta[DIAGNOSTICS_KEY]) if DIAGNOSTICS_KEY in meta else None


def variant_records(path: str | Path) -> list[dict]:
    """The records of a variant summary (``variants_<m>.parquet``) as
    ``core.variant_study.run_variant_error_study`` returned them: its columns, plus
    the measured ``wall_time_s``, ``time_per_step_s`` [s], ``cost_ratio_to_paper``
    and the number of timed runs (``repeats``, median kept) of each row from the
    provenance (``timings.runs``, same order)."""
    table = pq.read_table(str(path)).to_pylist()
    _, provenance = parquet_metadata(path)
    timings = provenance.get("timings", {}).get("runs", [])
    if len(timings) != len(table):
        raise ValueError(f"{path}: {len(table)} rows but {len(timings)} timed runs in its provenance")
    out = []
    for row, t in zip(table, timings):
        if (row["variant"], row["step_m"]) != (t["variant"], t["step_m"]):
            raise ValueError(f"{path}: provenance timings are not in the order of the rows")
        out.append({**row, **{k: t.get(k) for k in ("wall_time_s", "time_per_step_s",
                                                     "cost_ratio_to_paper", "repeats")}})
    return out


# --- MCAP --------------------------------------------------------------------
REPLAY_SECONDS = 20.0
MAX_FRAMES = 10_000
TOPIC_STATE, TOPIC_STIFFNESS, TOPIC_SCENE = "/finger/state", "/finger/stiffness", "/finger/scene"
FRAME_ID = "finger_base"
STIFFNESS_TERMS = ("K_psi", "K_l", "K_rho", "K_Et", "K_En")  # order of stiffness_terms_rows


def log_period_ns(rows: int) -> int:
    """Log-time spacing of consecutive rows [ns]: the run lasts REPLAY_SECONDS."""
    return max(1, int(round(REPLAY_SECONDS * 1e9 / max(1, rows - 1))))


def frame_rows(is_event: np.ndarray, max_frames: int = MAX_FRAMES) -> tuple[np.ndarray, int]:
    """Indices of the rows recorded on the MCAP channels, and the stride k.

    Every row when there are at most ``max_frames + 1``; otherwise every k-th
    row, every event row and the last row.
    """
    index, stride = frame_rows_without_events(is_event.shape[0], max_frames)
    events = np.flatnonzero(is_event)
    return (np.union1d(index, events) if events.size else index), stride


def frame_rows_without_events(rows: int, max_frames: int = MAX_FRAMES) -> tuple[np.ndarray, int]:
    """``frame_rows`` of a run of ``rows`` rows none of which is an event, computed
    without an array of the run's length."""
    stride = max(1, math.ceil((rows - 1) / max_frames))
    index = np.arange(0, rows, stride)
    return (index if index[-1] == rows - 1 else np.append(index, rows - 1)), stride


def _json_type(dtype: pa.DataType) -> Any:
    if pa.types.is_boolean(dtype):
        return "boolean"
    if pa.types.is_integer(dtype):
        return "integer"
    return ["number", "null"]  # NaN (undefined) is written as null


def state_schema(names) -> dict:
    """JSON schema of a ``finger.State`` message (one run row, SI units)."""
    props = {}
    for name in names:
        dtype, unit, description = _spec(name)
        props[name] = {"type": _json_type(dtype), "description": f"{description} [{unit}]"}
    return {"title": "finger.State", "type": "object", "properties": props,
            "required": list(names), "additionalProperties": False}


def _matrix_schema(description: str) -> dict:
    row = {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 2, "maxItems": 2}
    return {"type": "array", "items": row, "minItems": 2, "maxItems": 2, "description": description}


def stiffness_schema() -> dict:
    """JSON schema of a ``finger.Stiffness`` message: the terms of K_M and T."""
    props = {
        "step_index": {"type": "integer", "description": "row number in the run [1]"},
        "rho0": {"type": "number", "description": "commanded actuator length [m]"},
        "K_psi": _matrix_schema("joint stiffness of th_p, th_1 [N*m/rad]"),
        "K_l": _matrix_schema("dependent joints th_2..th_4 through G, Eq. (23) [N*m/rad]"),
        "K_rho": _matrix_schema("actuator, Eq. (25) [N*m/rad]"),
        "K_Et": _matrix_schema("object, tangential part, Eq. (24) [N*m/rad]"),
        "K_En": _matrix_schema("object, normal part, Eq. (24) [N*m/rad]"),
        "K_M": _matrix_schema("generalized stiffness K_M, the sum of the five terms [N*m/rad]"),
        "T": {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 2, "maxItems": 2,
              "description": "transmission T = d psi / d rho0 = (d th_p, d th_1)/d rho0 [rad/m]"},
    }
    return {"title": "finger.Stiffness", "type": "object", "properties": props,
            "required": list(props), "additionalProperties": False}


def _obj(props: dict, title: str | None = None, required=None) -> dict:
    out = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    out["required"] = list(props) if required is None else list(required)
    return out


def scene_update_schema() -> dict:
    """JSON schema of the ``foxglove.SceneUpdate`` messages written here.

    It describes the fields these messages use (entities with line, sphere and
    text primitives), with the names and types of Foxglove's SceneUpdate.
    """
    num = {"type": "number"}
    vec3 = _obj({"x": num, "y": num, "z": num}, "foxglove.Vector3")
    quat = _obj({"x": num, "y": num, "z": num, "w": num}, "foxglove.Quaternion")
    pose = _obj({"position": vec3, "orientation": quat}, "foxglove.Pose")
    color = _obj({"r": num, "g": num, "b": num, "a": num}, "foxglove.Color")
    time = _obj({"sec": {"type": "integer", "minimum": 0},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}, "time")
    duration = _obj({"sec": {"type": "integer"},
                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}, "duration")
    line = _obj({"type": {"type": "integer", "enum": [0, 1, 2]}, "pose": pose, "thickness": num,
                 "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": vec3},
                 "color": color, "colors": {"type": "array", "items": color},
                 "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}},
                "foxglove.LinePrimitive")
    sphere = _obj({"pose": pose, "size": vec3, "color": color}, "foxglove.SpherePrimitive")
    text = _obj({"pose": pose, "billboard": {"type": "boolean"}, "font_size": num,
                 "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}},
                "foxglove.TextPrimitive")
    empty = {"type": "array", "maxItems": 0}
    kv = _obj({"key": {"type": "string"}, "value": {"type": "string"}}, "foxglove.KeyValuePair")
    entity = _obj({
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": duration, "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": kv},
        "arrows": empty, "cubes": empty, "spheres": {"type": "array", "items": sphere},
        "cylinders": empty, "lines": {"type": "array", "items": line}, "triangles": empty,
        "texts": {"type": "array", "items": text}, "models": empty,
    }, "foxglove.SceneEntity")
    deletion = _obj({"timestamp": time, "type": {"type": "integer", "enum": [0, 1]},
                     "id": {"type": "string"}}, "foxglove.SceneEntityDeletion")
    return _obj({"deletions": {"type": "array", "items": deletion},
                 "entities": {"type": "array", "items": entity}}, "foxglove.SceneUpdate")


class _JsonTemplate:
    """A JSON document with slots, filled once per message.

    Built from a document whose slot leaves are the strings ``"@name@"``
    (``slot(name)``); ``messages`` puts JSON literals (``literal_columns``) in the slots
    in order of appearance. Writing 10^4-10^5 messages this way is several times
    faster than ``json.dumps`` per message, and gives the same text.
    """

    _SLOT = re.compile(r'"@(\w+)@"')

    def __init__(self, document: dict):
        text = json.dumps(document, separators=(",", ":")).replace("%", "%%")
        self.names = self._SLOT.findall(text)
        self.text = self._SLOT.sub("%s", text)

    def messages(self, literal_columns: dict[str, list[str]]) -> list[bytes]:
        """One message per row of ``literal_columns`` (slot name -> literals)."""
        text = self.text
        return [(text % values).encode() for values in zip(*(literal_columns[n] for n in self.names))]


def slot(name: str) -> str:
    """A slot of a ``_JsonTemplate`` document."""
    return f"@{name}@"


def literals(values: np.ndarray) -> list[str]:
    """JSON literals of an array: booleans, integers, floats (NaN and inf as null)."""
    return literal_columns({"values": values})["values"]


def literal_columns(columns: dict[str, np.ndarray]) -> dict[str, list[str]]:
    """``literals`` of several arrays (name -> array), each distinct float formatted once:
    Python's shortest round-trip ``repr`` is most of the cost of writing a message, and
    many of a frame's numbers recur (constant points, zero forces before contact, the
    columns the state and stiffness messages share). Floats are told apart by their
    bits, so 0.0 and -0.0 keep their own literals; ``core.model.float_text`` writes
    the ``repr`` of the distinct ones."""
    from core.model.float_text import json_literals

    out, floats = {}, {}
    for name, values in columns.items():
        values = np.asarray(values)
        if values.dtype.kind == "b":
            out[name] = ["true" if v else "false" for v in values.tolist()]
        elif values.dtype.kind in "iu":
            out[name] = [str(v) for v in values.tolist()]
        else:
            floats[name] = np.ascontiguousarray(values, dtype=np.float64)
    if floats:
        every = np.concatenate(list(floats.values()))
        bits, where = np.unique(every.view(np.int64), return_inverse=True)
        distinct = bits.view(np.float64)
        text = np.array(json_literals(distinct), dtype=object)
        start = 0
        for name, values in floats.items():
            out[name] = text[where[start:start + values.size]].tolist()
            start += values.size
    return {name: out[name] for name in columns}


def _matrix_slots(name: str) -> list:
    return [[slot(f"{name}_00"), slot(f"{name}_01")], [slot(f"{name}_10"), slot(f"{name}_11")]]


def state_document(names) -> dict:
    """The ``finger.State`` message of one row, a slot per column ``names``."""
    return {name: slot(name) for name in names}


def stiffness_document() -> dict:
    """The ``finger.Stiffness`` message of one row, with slots ``step_index``, ``rho0``,
    ``T_p``, ``T_1`` (the table's columns) and ``<term>_<i><j>`` for each matrix."""
    doc = {"step_index": slot("step_index"), "rho0": slot("rho0")}
    doc.update({name: _matrix_slots(name) for name in (*STIFFNESS_TERMS, "K_M")})
    doc["T"] = [slot("T_p"), slot("T_1")]
    return doc


def stiffness_values(terms: np.ndarray) -> dict[str, np.ndarray]:
    """The matrix slots of ``stiffness_document`` from ``stiffness_terms_rows`` of the
    rows, (n, 5, 2, 2) [N*m/rad]: each term and their sum K_M."""
    mats = dict(zip(STIFFNESS_TERMS, np.moveaxis(terms, 1, 0)))
    mats["K_M"] = terms.sum(axis=1)
    return {f"{name}_{i}{j}": m[:, i, j] for name, m in mats.items() for i in range(2) for j in range(2)}


# Scene colours (r, g, b, a).
_LINK, _ACTUATOR, _JOINT = (0.25, 0.25, 0.3, 1.0), (0.1, 0.4, 0.9, 1.0), (0.1, 0.1, 0.1, 1.0)
_OPEN, _TOUCH, _OBJECT = (0.6, 0.6, 0.6, 1.0), (0.1, 0.7, 0.2, 1.0), (0.85, 0.15, 0.15, 1.0)
_STATE_NAMES = {0: "no contact", 1: "first contact", 2: "both contacts"}
_JOINT_POINTS = ("O", "pivot_d", "distal", "b_c", "c_d", "attach", "ground")
#: (point, diameter [m], colour, established from contact state) of the contact and object points.
_MARKERS = (("x_p", 0.003, None, 1), ("x_q", 0.003, None, 2),
            ("p_c", 0.002, _OBJECT, None), ("q_c", 0.002, _OBJECT, None))


def _color(c) -> dict:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


_ORIENTATION = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _ORIENTATION}


def _pt(name: str) -> dict:
    return {"x": slot(f"x_{name}"), "y": slot(f"y_{name}"), "z": 0.0}


def _sphere(name: str, diameter: float, color) -> dict:
    return {"pose": {"position": _pt(name), "orientation": _ORIENTATION},
            "size": {"x": diameter, "y": diameter, "z": diameter}, "color": color}


def _line_list(pairs, color, thickness: float) -> dict:
    """A LINE_LIST (type 2): one segment per pair of points."""
    return {"type": 2, "pose": _IDENTITY, "thickness": thickness, "scale_invariant": False,
            "points": [_pt(n) for pair in pairs for n in pair], "color": _color(color),
            "colors": [], "indices": []}


def scene_document() -> dict:
    """The ``foxglove.SceneUpdate`` of one row, with slots for what moves.

    One entity ``finger`` in frame ``finger_base``: the bars of
    ``core.model.layout.LINKS`` (the actuator rho in blue), the joints, the
    contact points x_p and x_q (grey, green once established) and the object
    points p_c and q_c (red), and a label with rho0 and the contact state.
    """
    from core.model.layout import LINKS

    bars = [(i, j) for name, i, j in LINKS if name != "rho"]
    actuator = [(i, j) for name, i, j in LINKS if name == "rho"]
    spheres = [_sphere(n, 0.0025, _color(_JOINT)) for n in _JOINT_POINTS]
    spheres += [_sphere(n, d, _color(c) if c else slot(f"color_{n}")) for n, d, c, _ in _MARKERS]
    text = {"pose": {"position": {"x": 0.0, "y": -0.01, "z": 0.0}, "orientation": _ORIENTATION},
            "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": _color(_JOINT), "text": slot("label")}
    entity = {"timestamp": {"sec": slot("sec"), "nsec": slot("nsec")}, "frame_id": FRAME_ID,
              "id": "finger", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
              "metadata": [], "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [],
              "lines": [_line_list(bars, _LINK, 0.0015), _line_list(actuator, _ACTUATOR, 0.001)],
              "triangles": [], "texts": [text], "models": []}
    return {"deletions": [], "entities": [entity]}


def scene_points(columns, p: np.ndarray, rows: np.ndarray, distal_length: float) -> dict:
    """Positions [m] of every drawn point at the selected rows: name -> (n, 2).

    From ``core.model.layout.joint_paths`` (reading R12, docs/reading.md); x_q
    uses the row's frozen l_q once the second contact is established.
    """
    from core.model.layout import joint_paths

    return joint_paths(columns["theta_p"][rows], columns["theta_1"][rows], p,
                       distal_length=distal_length, l_q=columns["l_q"][rows])


def scene_values(columns, points: dict, rows: np.ndarray, period: int) -> dict:
    """The slots of ``scene_document`` at the selected rows (positions in ``columns``):
    the points' coordinates (``scene_points`` of those rows), the contact markers'
    colours, the label and the time stamp; numbers as arrays, the rest as JSON text."""
    values = {}
    for name, xy in points.items():
        values[f"x_{name}"], values[f"y_{name}"] = xy[:, 0], xy[:, 1]
    state = columns["contact_state"][rows]
    colors = {True: json.dumps(_color(_TOUCH)), False: json.dumps(_color(_OPEN))}
    for name, _, _, needs in _MARKERS:
        if needs is not None:
            values[f"color_{name}"] = [colors[bool(s >= needs)] for s in state.tolist()]
    values["label"] = [json.dumps(f"rho0 = {r * 1e3:.4f} mm, {_STATE_NAMES.get(s, s)}")
                       for r, s in zip(columns["rho0"][rows].tolist(), state.tolist())]
    stamps = columns["step_index"][rows] * period
    values["sec"], values["nsec"] = stamps // 1_000_000_000, stamps % 1_000_000_000
    return values


MCAP_BLOCK = 500  # frames whose messages are built at once


def frame_messages(columns, terms: np.ndarray, p: np.ndarray, rows: np.ndarray, period: int,
                   distal_length: float) -> dict[str, list[bytes]]:
    """The messages of the selected rows (positions in ``columns``), topic -> one per
    row: ``finger.State`` (every column), ``finger.Stiffness`` (``terms``:
    ``stiffness_terms_rows`` of those rows) and ``foxglove.SceneUpdate``. The three
    share one pass of ``literal_columns``, so their slot names are one namespace: the
    table's columns, ``<term>_<i><j>`` and the scene's ``x_<point>``, ``y_<point>``."""
    scene = scene_values(columns, scene_points(columns, p, rows, distal_length), rows, period)
    numbers = {name: np.asarray(values)[rows] for name, values in columns.items()}
    numbers.update(stiffness_values(terms))
    numbers.update({k: v for k, v in scene.items() if isinstance(v, np.ndarray)})
    text = literal_columns(numbers)
    text.update({k: v for k, v in scene.items() if not isinstance(v, np.ndarray)})
    return {TOPIC_STATE: _JsonTemplate(state_document(columns)).messages(text),
            TOPIC_STIFFNESS: _JsonTemplate(stiffness_document()).messages(text),
            TOPIC_SCENE: _JsonTemplate(scene_document()).messages(text)}


#: Frames from which a recording's messages are built by worker processes.
PARALLEL_FRAMES = 4 * MCAP_BLOCK


def mcap_workers(frames: int) -> int:
    """How many processes build the messages of a recording of ``frames`` frames:
    ``core.processes.fork_workers`` for long recordings, else 1 (this process)."""
    from core.processes import fork_workers

    return 1 if frames < PARALLEL_FRAMES else fork_workers()


_JOB = None  # the _MessageJob a forked worker builds blocks of (inherited, never pickled)


def _worker_block(start: int):
    return _JOB.block(start)


@dataclass
class _MessageJob:
    """The messages of a recording's frames, block by block (``frame_messages``)."""

    columns: dict
    terms: np.ndarray
    p: np.ndarray
    period: int
    distal_length: float

    def block(self, start: int) -> tuple[np.ndarray, dict[str, list[bytes]]]:
        rows = np.arange(start, min(start + MCAP_BLOCK, self.columns["step_index"].size))
        return rows, frame_messages(self.columns, self.terms[rows], self.p, rows, self.period,
                                    self.distal_length)

    def blocks(self, workers: int | None = None):
        """(rows, messages) of every block in order; built by ``workers`` forked
        processes (default ``mcap_workers``) when more than one, which inherit the
        columns instead of receiving them."""
        global _JOB
        frames = self.columns["step_index"].size
        starts = range(0, frames, MCAP_BLOCK)
        workers = mcap_workers(frames) if workers is None else workers
        if workers <= 1:
            yield from map(self.block, starts)
            return
        from core.processes import fork_context, quiet_child

        _JOB = self
        try:
            pool = fork_context().Pool(workers, initializer=quiet_child)
        finally:
            _JOB = None  # the workers hold their copy; this process needs none
        try:
            yield from pool.imap(_worker_block, starts)
            pool.close()
            pool.join()
        finally:
            pool.terminate()  # this process failed or was interrupted: the workers go too


@dataclass
class Frames:
    """The rows of a run its recording shows (``frame_rows``): their ``run_columns``
    (``step_index`` = their row numbers in the run), their sweep rows (``ksm.C_*``),
    the stride and the run's row count."""

    columns: dict
    sweep_rows: np.ndarray
    stride: int
    rows: int


def mcap_frames(sweep, reference=None) -> Frames:
    """The ``Frames`` of a run (``core.model.api.Sweep``, with its KSM reference): only
    these rows' derived columns are computed."""
    from core.model.ksm import C_EVENT

    rows, stride = frame_rows(sweep.rows[:, C_EVENT] != 0.0)
    columns = run_columns(sweep_part(sweep, rows),
                          None if reference is None else sweep_part(reference, rows))
    columns["step_index"] = rows.astype(np.int64)
    return Frames(columns, np.ascontiguousarray(sweep.rows[rows]), stride, len(sweep))


def write_mcap(path: str | Path, frames: Frames, p: np.ndarray, *, config_yaml: str,
               config_text: str, config_name: str, provenance: dict, distal_length: float,
               tool: str, diagnostics: dict | None = None, workers: int | None = None) -> dict:
    """Write one run as an MCAP recording at ``path``.

    ``frames`` are the run's recorded rows (``mcap_frames``), from whose sweep rows
    the stiffness terms are evaluated; ``p`` the design vector; ``distal_length``
    the drawn second phalanx [m]; ``diagnostics`` (a KSM run's, JSON-able) joins the
    ``finger`` metadata record; ``workers`` the processes building the messages of a
    long recording (default ``mcap_workers``; the file is the same for any number).
    Returns what was recorded: message counts per topic, the stride and the log
    period [ns].
    """
    from core.mcap_writer import BatchWriter
    from core.model.points import stiffness_terms_rows

    columns, n = frames.columns, frames.rows
    index = columns["step_index"]
    period = log_period_ns(n)
    terms = stiffness_terms_rows(frames.sweep_rows, p)
    info = {"stride": frames.stride, "log_period_ns": period, "rows": n, "frames": int(index.size),
            "topics": [TOPIC_STATE, TOPIC_STIFFNESS, TOPIC_SCENE]}
    with open(path, "wb") as f:
        writer = BatchWriter(f)
        try:
            writer.start(profile="", library=tool)
            channels = {}
            for topic, name, schema in ((TOPIC_STATE, "finger.State", state_schema(list(columns))),
                                        (TOPIC_STIFFNESS, "finger.Stiffness", stiffness_schema()),
                                        (TOPIC_SCENE, "foxglove.SceneUpdate", scene_update_schema())):
                sid = writer.register_schema(name=name, encoding="jsonschema",
                                             data=json.dumps(schema, sort_keys=True).encode())
                channels[topic] = writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid,
                    metadata={"stride": str(frames.stride), "log_period_ns": str(period)})
            # Frames go out in blocks, all three topics per block: the messages of a few blocks
            # are alive at a time, so memory is bounded by the blocks, not the run.
            job = _MessageJob(columns, terms, p, period, distal_length)
            for block, messages in job.blocks(workers):
                for topic, data in messages.items():
                    writer.add_messages(channels[topic], index[block] * period, index[block], data)
            record = {"config": config_yaml, "provenance": json.dumps(provenance, sort_keys=True),
                      "recording": json.dumps(info, sort_keys=True)}
            if diagnostics is not None:
                record["diagnostics"] = json.dumps(diagnostics, sort_keys=True)
            writer.add_metadata("finger", record)
            writer.add_attachment(create_time=0, log_time=0, name=config_name,
                                  media_type="application/yaml", data=config_text.encode())
            writer.finish()
        finally:
            writer.close()  # its compression thread, also when a block fails
    return info


def read_mcap(path: str | Path) -> dict:
    """Everything in a recording written by ``write_mcap``, decoded.

    Returns {"schemas": topic -> JSON schema, "messages": topic -> list of
    (log_time [ns], message dict), "metadata": name -> dict, "attachments":
    name -> bytes}.
    """
    from mcap.reader import make_reader

    out = {"schemas": {}, "messages": {}, "metadata": {}, "attachments": {}}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out["schemas"].setdefault(channel.topic, json.loads(schema.data))
            out["messages"].setdefault(channel.topic, []).append(
                (message.log_time, json.loads(message.data)))
        for record in reader.iter_metadata():
            out["metadata"][record.name] = dict(record.metadata)
        for attachment in reader.iter_attachments():
            out["attachments"][attachment.name] = attachment.data
    return out
