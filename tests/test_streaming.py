"""A run computed part by part as it is written (core.model.chunks, core.runs.StreamedQSM):
the same rows, columns and messages, to the bit, as the run computed whole."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from core import datasets, study_output
from core.config import load_config
from core.model import api, ksm, points
from core.model.chunks import ksm_row_chunks, qsm_row_chunks

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


@pytest.fixture(scope="module")
def paper():
    return load_config(PAPER)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@pytest.mark.parametrize("mechanism", ["a", "d"])
def test_sweeps_continued_part_by_part_give_the_rows_of_one_sweep(paper, mechanism):
    """Parts of 1, 7 and 1000 grid points (the last longer than the grid): the KSM's
    rows, its two contact events included, and the QSM's are those of one call."""
    p = paper.mechanisms[mechanism].design.as_vector()
    grid = np.linspace(paper.sweep.rho0_start, paper.sweep.rho0_stop, 601)
    whole_ksm, whole_qsm = api.ksm_rows(p, grid, exact=True), api.qsm_rows(p, grid)
    assert int(whole_ksm[:, ksm.C_EVENT].sum()) == 2
    for rows in (1, 7, 1000):
        parts = list(ksm_row_chunks(p, grid, rows))
        assert len(parts) == -(-grid.size // rows)
        assert _bits(np.concatenate(parts)) == _bits(whole_ksm), rows
        parts = list(qsm_row_chunks(p, grid, rows))
        assert [len(q) for q in parts] == [min(rows, grid.size - s) for s in range(0, grid.size, rows)]
        assert _bits(np.concatenate(parts)) == _bits(whole_qsm), rows


def test_uncompiled_sweeps_continued_part_by_part_give_the_rows_of_one_sweep():
    """The same with the kernels uncompiled (a process of its own: a process keeps its mode)."""
    script = (
        "import numpy as np\n"
        "from core.model.design import paper_design\n"
        "from core.model import api\n"
        "from core.model.chunks import ksm_row_chunks, qsm_row_chunks\n"
        "p = paper_design('d').as_vector()\n"
        "g = np.linspace(0.015, 0.0345, 151)\n"
        "k, q = api.ksm_rows(p, g), api.qsm_rows(p, g)\n"
        "ck, cq = np.concatenate(list(ksm_row_chunks(p, g, 7))), np.concatenate(list(qsm_row_chunks(p, g, 7)))\n"
        "print(int(k[:, 5].sum()), k.tobytes() == ck.tobytes(), q.tobytes() == cq.tobytes())\n")
    env = {**os.environ, "FINGER_KERNELS": "python"}
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True,
                         text=True, check=True, timeout=300)
    assert out.stdout.split() == ["2", "True", "True"]


def test_a_failing_part_raises_as_the_whole_sweep_does():
    """A design whose path leaves the four-bar workspace near 27.69 mm (the second
    contact out of reach): the part that reaches the exit raises the error
    ``ksm_rows`` raises, at the same rho0."""
    from core.model.design import paper_design
    from core.model.errors import WorkspaceExit

    p = paper_design("a").replace(x_qc=0.020, y_qc=0.036).as_vector()
    grid = np.linspace(0.015, 0.03, 200)
    with pytest.raises(WorkspaceExit) as whole:
        api.ksm_rows(p, grid)
    with pytest.raises(WorkspaceExit) as parts:
        list(ksm_row_chunks(p, grid, 16))
    assert parts.value.rho0 == whole.value.rho0


def test_the_reference_columns_are_those_evaluate_gives(paper):
    """rho and th_q of ``actuator_and_distal`` equal ``evaluate``'s to the bit, NaN
    outside the workspace alike."""
    p = paper.mechanisms["c"].design.as_vector()
    rows = api.ksm_rows(p, np.linspace(paper.sweep.rho0_start, paper.sweep.rho0_stop, 50))
    rows[3, ksm.C_TH1] = 10.0  # outside the four-bar's range
    full = points.evaluate(rows, p)
    names = list(points.DERIVED_COLUMNS)
    columns = [names.index(n) for n in points.REFERENCE_DERIVED]
    mine = points.actuator_and_distal(rows, p)
    assert np.isnan(mine[3]).all() and np.isnan(full[3, columns]).all()
    assert _bits(mine) == _bits(full[:, columns])


def _without_wall_clock(provenance: dict) -> dict:
    provenance = dict(provenance, timings=dict(provenance["timings"]))
    provenance.pop("created_utc")
    provenance["timings"].pop("wall_s")
    provenance["timings"].pop("reference_wall_s")
    return provenance


def _messages(path: Path) -> list:
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def test_a_streamed_run_writes_the_files_of_the_run_computed_whole(paper, tmp_path, monkeypatch):
    """``finger sweep``'s path (keep_runs False) computes the paper's QSM and its
    reference 7 rows at a time: the same column bytes, field units, schema metadata
    (but the wall clock) and MCAP messages as the run held whole, 143 row groups."""
    whole = study_output.sweep_study(paper, tmp_path / "whole", mechanisms=["a"], model="qsm",
                                     steps=[20e-6])
    monkeypatch.setattr(datasets, "CHUNK_ROWS", 7)
    streamed = study_output.sweep_study(paper, tmp_path / "streamed", mechanisms=["a"],
                                        model="qsm", steps=[20e-6], keep_runs=False)
    assert whole.runs and not streamed.runs
    a = pq.read_table(tmp_path / "whole" / "qsm_a_20um.parquet")
    b_file = pq.ParquetFile(tmp_path / "streamed" / "qsm_a_20um.parquet")
    b = b_file.read()
    assert b_file.num_row_groups == 143 and b.num_rows == 1001
    assert a.schema.equals(b.schema, check_metadata=False)
    assert [f.metadata for f in a.schema] == [f.metadata for f in b.schema]  # the units
    meta_a, meta_b = dict(a.schema.metadata), dict(b.schema.metadata)
    prov_a = json.loads(meta_a.pop(datasets.PROVENANCE_KEY))
    prov_b = json.loads(meta_b.pop(datasets.PROVENANCE_KEY))
    assert meta_a == meta_b
    assert _without_wall_clock(prov_a) == _without_wall_clock(prov_b)
    assert prov_b["timings"]["reference_iterations"] > 1000 and prov_b["timings"]["wall_s"] > 0
    for name in a.column_names:
        assert a[name].to_numpy().tobytes() == b[name].to_numpy().tobytes(), name
    assert _messages(tmp_path / "whole" / "qsm_a_20um.mcap") == \
        _messages(tmp_path / "streamed" / "qsm_a_20um.mcap")
    entries = {e["format"]: e for e in streamed.entries}
    assert entries["parquet"]["rows"] == 1001
    assert entries["parquet"]["timings"] == prov_b["timings"]


def test_a_reference_failing_in_the_child_is_reported_as_in_this_process(paper, monkeypatch):
    """The design whose path leaves the workspace near 27.69 mm, streamed: the error
    from the reference computed in a forked child is the one computed here."""
    from core import processes, runs
    from core.config import ConfigError
    from core.model.design import paper_design

    bad = paper_design("a").replace(x_qc=0.020, y_qc=0.036).as_vector()
    messages = []
    for workers in (2, 1):
        monkeypatch.setattr(processes, "fork_workers", lambda most=2, n=workers: n)
        run = runs.StreamedQSM(paper, "a", 20e-6, chunk_rows=64)
        run.p = bad
        with pytest.raises(ConfigError) as failed:
            list(run.column_chunks())
        messages.append(str(failed.value))
    assert messages[0] == messages[1]
    assert "ksm-exact reference" in messages[0] and "27.6" in messages[0]


def test_a_grid_made_part_by_part_has_the_points_of_the_array():
    """``QSMGrid`` slices and points are ``qsm_grid``'s floats, to the bit; the chunked
    sweeps take it for the array."""
    from core.model.grid import QSMGrid, qsm_grid

    whole, lazy = qsm_grid(0.015, 0.035, 0.02e-6), QSMGrid(0.015, 0.035, 0.02e-6)
    assert len(lazy) == whole.size == 1_000_001
    for a, b in ((0, 7), (16_383, 32_768), (999_990, 1_000_001)):
        assert _bits(lazy[a:b]) == _bits(whole[a:b])
    assert [lazy[k] for k in (0, 123_457, -1)] == [whole[k] for k in (0, 123_457, -1)]
    from core.model.design import paper_design
    p = paper_design("a").as_vector()
    small, small_lazy = qsm_grid(0.015, 0.035, 20e-6), QSMGrid(0.015, 0.035, 20e-6)
    for chunks in (ksm_row_chunks, qsm_row_chunks):
        assert _bits(np.concatenate(list(chunks(p, small_lazy, 64)))) == \
            _bits(np.concatenate(list(chunks(p, small, 64))))


@pytest.mark.parametrize("rows", [2, 10_001, 10_002, 20_001, 1_000_001, 1_234_567])
def test_the_frames_of_a_run_without_events_follow_from_its_length(rows):
    index, stride = datasets.frame_rows_without_events(rows)
    expected, expected_stride = datasets.frame_rows(np.zeros(rows, dtype=bool))
    assert stride == expected_stride and index.dtype == expected.dtype
    assert np.array_equal(index, expected)
