"""core.datasets, core.output and the studies (core.runs, core.study_output): what is
written is what was computed.

Files are reopened with pyarrow, pandas and the mcap reader; every MCAP
message is validated against its channel's JSON schema; values are compared
with the in-memory runs and with invariants (K_M = sum of its terms, constant
link lengths in the drawing, log time = step index x period).
"""
from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from core import datasets, runs, study_output, study_plan

ROOT = Path(__file__).resolve().parents[1]
from core.config import load_config
from core.model.api import ksm_sweep
from core.model.layout import LINKS, design_lengths
from core.output import OutputError, OutputExistsError, OutputSession, read_manifest

PAPER = ROOT / "configs" / "paper.yaml"


@pytest.fixture(scope="module")
def paper():
    return load_config(PAPER)


@pytest.fixture(scope="module")
def written(paper, tmp_path_factory):
    """KSM of mechanism (a) and its QSM at 0.2 mm, written by sweep_study."""
    out = tmp_path_factory.mktemp("datasets")
    ksm = study_output.sweep_study(paper, out, mechanisms=["a"])
    qsm = study_output.sweep_study(paper, out, mechanisms=["a"], model="qsm", steps=[2e-4])
    return out, ksm.runs[0], qsm.runs[0]


# --- Parquet -----------------------------------------------------------------
def test_parquet_has_every_documented_column_with_its_unit(written):
    out, ksm, qsm = written
    units = datasets.parquet_units(out / "ksm_a.parquet")
    assert list(units) == list(datasets.COLUMNS)
    assert units["rho0"] == "m" and units["theta_p"] == "rad" and units["f_np"] == "N"
    assert units["K_M_pp"] == "N*m/rad" and units["T_p"] == "rad/m"
    qsm_units = datasets.parquet_units(out / "qsm_a_0.2mm.parquet")
    assert list(qsm_units) == [*datasets.COLUMNS, *datasets.REFERENCE_COLUMNS]
    assert qsm_units["err_theta_p"] == "rad" and qsm_units["err_rho"] == "m"
    # every unit is a unit the config parser reads, of the SI factor 1
    from core import units as unit_parser
    for unit in qsm_units.values():
        assert unit_parser.parse_unit(unit).factor == 1


def test_parquet_values_equal_the_run_in_memory(written, paper):
    out, ksm, _ = written
    df = pd.read_parquet(out / "ksm_a.parquet")
    assert len(df) == ksm.rows == 201 + 2  # grid + the two located contact events
    for name in ("rho0", "theta_p", "theta_1", "rho", "theta_q", "f_np", "margin_p", "tau_rho"):
        np.testing.assert_array_equal(df[name].to_numpy(), ksm.sweep[name])
    # an independent KSM sweep gives the same numbers (deterministic model)
    again = ksm_sweep(paper.mechanisms["a"].design, paper.sweep.rho0_grid())
    np.testing.assert_array_equal(df["theta_p"].to_numpy(), again["theta_p"])
    assert df["step_index"].tolist() == list(range(len(df)))
    assert (df["contact_p"] == (df["contact_state"] >= 1)).all()
    assert (df["contact_q"] == (df["contact_state"] == 2)).all()
    events = df[df["is_event"]]
    assert events["rho0"].to_numpy() * 1e3 == pytest.approx([21.637, 25.663], abs=1e-3)
    assert events["contact_state"].tolist() == [1, 2]


def test_parquet_qsm_discrepancy_is_qsm_minus_ksm(written, paper):
    out, _, qsm = written
    table = pq.read_table(out / "qsm_a_0.2mm.parquet").to_pandas()
    assert len(table) == 101  # (35 - 15) mm / 0.2 mm + 1
    np.testing.assert_allclose(np.diff(table["rho0"]), 2e-4, rtol=1e-9)
    np.testing.assert_array_equal(table["err_theta_p"], table["theta_p"] - table["ksm_theta_p"])
    np.testing.assert_array_equal(table["err_rho"], table["rho"] - table["ksm_rho"])
    assert table["err_theta_p"].iloc[0] == 0.0  # the QSM starts from the KSM solution
    ref = ksm_sweep(paper.mechanisms["a"].design, table["rho0"].to_numpy()).grid_only()
    np.testing.assert_array_equal(table["ksm_theta_q"], ref["theta_q"])
    # the explicit steps drift from the equilibrium (Fig. 6: a few mrad at 0.2 mm)
    assert 1e-3 < table["err_theta_p"].abs().max() < 1e-2


def test_parquet_metadata_holds_the_resolved_config_and_provenance(written, paper, tmp_path):
    out, ksm, _ = written
    config_yaml, prov = datasets.parquet_metadata(out / "ksm_a.parquet")
    assert yaml.safe_load(config_yaml) == paper.resolved
    assert prov["config"]["sha256"] == hashlib.sha256(PAPER.read_bytes()).hexdigest()
    assert prov["run"] == {"kind": "ksm", "mechanism": "a", "model": "ksm-exact",
                           "step_m": None, "rows": 203}
    assert prov["timings"]["wall_s"] > 0
    assert prov["timings"]["iterations"] == int(ksm.sweep["newton_iterations"].sum())
    # the stored config is itself a valid config giving the same designs
    (tmp_path / "resolved.yaml").write_text(config_yaml)
    again = load_config(tmp_path / "resolved.yaml")
    assert again.mechanisms["d"].design == paper.mechanisms["d"].design


def test_error_summary_table(paper, tmp_path):
    result = study_output.error_study(paper, tmp_path, steps=[2e-4, 2e-5])
    table = pd.read_parquet(tmp_path / "error_a.parquet")
    assert table["step"].tolist() == [2e-4, 2e-5]
    assert table["qsm_iterations"].tolist() == [100, 1000]
    for i, step in enumerate(("0.2mm", "20um")):
        run = pd.read_parquet(tmp_path / f"qsm_a_{step}.parquet")
        assert table["max_abs_err_theta_p"][i] == run["err_theta_p"].abs().max()
        assert table["final_abs_err_theta_q"][i] == abs(run["err_theta_q"].iloc[-1])
        assert table["max_abs_err_rho"][i] == run["err_rho"].abs().max()
        assert table["rho0_at_max_err_theta_p"][i] == run["rho0"][run["err_theta_p"].abs().idxmax()]
        assert table["ksm_newton_iterations"][i] == result.runs[i].reference_iterations
    # first order: ten times smaller steps, several times smaller error
    assert table["max_abs_err_theta_p"][1] < table["max_abs_err_theta_p"][0] / 3
    assert datasets.parquet_units(tmp_path / "error_a.parquet")["max_abs_err_rho"] == "m"
    _, prov = datasets.parquet_metadata(tmp_path / "error_a.parquet")
    assert [r["iterations"] for r in prov["timings"]["runs"]] == [100, 1000]
    assert all(r["wall_s"] > 0 and r["reference_wall_s"] > 0 for r in prov["timings"]["runs"])


def test_error_measures_gathered_part_by_part_equal_those_of_the_whole_run(paper):
    run = runs.run_qsm(paper, "a", 2e-5)
    whole = {k: np.abs(v) for k, v in run.discrepancy().items()}
    measures = runs.ErrorMeasures()
    for cols in datasets.run_column_chunks(run.sweep, run.reference, rows=64):  # 1001 rows: 16 parts
        measures.add(cols)
    for k, e in whole.items():
        assert measures.largest[k] == e.max() and measures.final[k] == e[-1], k
    assert measures.row_of_largest_theta_p == int(np.argmax(whole["theta_p"])) > 64
    assert run.errors.largest == measures.largest  # computed on use, without a write

    # a NaN is the largest, at its first row, as np.max and np.argmax have it
    parts = [np.array([1.0, -3.0]), np.array([2.0, np.nan]), np.array([np.nan, 5.0])]
    nan = runs.ErrorMeasures()
    for e in parts:
        nan.add({"err_theta_p": e, "err_theta_q": -e, "err_rho": e})
    assert math.isnan(nan.largest["theta_p"]) and nan.row_of_largest_theta_p == 3
    assert nan.final["rho"] == 5.0


# --- MCAP --------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording(written):
    out, ksm, _ = written
    return datasets.read_mcap(out / "ksm_a.mcap"), ksm


def test_every_mcap_message_decodes_against_its_schema(recording):
    rec, ksm = recording
    assert set(rec["messages"]) == {"/finger/state", "/finger/stiffness", "/finger/scene"}
    for topic, messages in rec["messages"].items():
        validator = jsonschema.Draft202012Validator(rec["schemas"][topic])
        assert len(messages) == ksm.rows  # not decimated below MAX_FRAMES
        for _, message in messages:
            validator.validate(message)
    assert rec["schemas"]["/finger/scene"]["title"] == "foxglove.SceneUpdate"


def test_mcap_log_time_is_step_index_times_period(recording):
    rec, ksm = recording
    period = datasets.log_period_ns(ksm.rows)
    times = [t for t, _ in rec["messages"]["/finger/state"]]
    assert times == [i * period for i in range(ksm.rows)]
    assert times[-1] == pytest.approx(datasets.REPLAY_SECONDS * 1e9, rel=1e-6)
    assert [m["step_index"] for _, m in rec["messages"]["/finger/state"]] == list(range(ksm.rows))


def test_mcap_state_equals_parquet_rows(recording, written):
    rec, _ = recording
    df = pd.read_parquet(written[0] / "ksm_a.parquet")
    state = pd.DataFrame([m for _, m in rec["messages"]["/finger/state"]])
    assert list(state.columns) == list(df.columns)
    for name in df.columns:
        want = df[name].to_numpy()
        got = state[name].to_numpy(dtype=want.dtype if want.dtype.kind != "f" else float)
        np.testing.assert_array_equal(got, want, err_msg=name)  # NaN (null) included


def test_mcap_stiffness_terms_sum_to_K_M(recording):
    rec, ksm = recording
    for _, m in rec["messages"]["/finger/stiffness"]:
        i = m["step_index"]
        total = sum(np.array(m[k], dtype=float) for k in datasets.STIFFNESS_TERMS)
        np.testing.assert_allclose(np.array(m["K_M"]), total, rtol=1e-12, atol=0)
        c = ksm.sweep.columns
        np.testing.assert_allclose(total, [[c["K_M_pp"][i], c["K_M_p1"][i]],
                                           [c["K_M_p1"][i], c["K_M_11"][i]]], rtol=1e-9, atol=1e-15)
        assert m["T"] == [c["T_p"][i], c["T_1"][i]]


def test_mcap_scene_draws_rigid_links_and_the_contact_points(recording, paper):
    rec, ksm = recording
    p = paper.mechanisms["a"].design.as_vector()
    want = design_lengths(p)
    bars = [name for name, _, _ in LINKS if name != "rho"]
    for _, update in rec["messages"]["/finger/scene"][::10]:
        (entity,) = update["entities"]
        pts = entity["lines"][0]["points"]
        assert len(pts) == 2 * len(bars)
        for k, name in enumerate(bars):
            a, b = pts[2 * k], pts[2 * k + 1]
            length = math.hypot(b["x"] - a["x"], b["y"] - a["y"])
            if name in want:
                assert length == pytest.approx(want[name], rel=1e-9), name
    # contact point x_p of the drawing = Eq. (16) in the table; green once in contact
    for i in (0, 100, ksm.rows - 1):
        (entity,) = rec["messages"]["/finger/scene"][i][1]["entities"]
        x_p = entity["spheres"][7]["pose"]["position"]
        assert (x_p["x"], x_p["y"]) == pytest.approx((ksm.sweep["x_p"][i], ksm.sweep["y_p"][i]))
        green = entity["spheres"][7]["color"]["g"] == 0.7
        assert green == bool(ksm.sweep["contact_state"][i] >= 1)
    # the actuator line has length rho (Eq. 14)
    (entity,) = rec["messages"]["/finger/scene"][150][1]["entities"]
    a, b = entity["lines"][1]["points"]
    assert math.hypot(b["x"] - a["x"], b["y"] - a["y"]) == pytest.approx(ksm.sweep["rho"][150])


def test_mcap_metadata_and_config_attachment(recording, paper):
    rec, _ = recording
    meta = rec["metadata"]["finger"]
    assert yaml.safe_load(meta["config"]) == paper.resolved
    assert json.loads(meta["provenance"])["config"]["sha256"] == paper.sha256
    assert json.loads(meta["recording"])["stride"] == 1
    assert rec["attachments"]["paper.yaml"].decode() == PAPER.read_text()


def test_decimation_keeps_events_and_last_row():
    is_event = np.zeros(100_001, dtype=bool)
    is_event[[12_345, 54_321]] = True
    rows, stride = datasets.frame_rows(is_event)
    assert stride == 10
    assert rows.size == 10_001 + 2
    assert {0, 12_345, 54_321, 100_000} <= set(rows.tolist())
    small, stride = datasets.frame_rows(np.zeros(10_001, dtype=bool))
    assert stride == 1 and small.size == 10_001


def test_same_config_same_bytes_apart_from_provenance(paper, tmp_path):
    run = runs.run_ksm(paper, "b")
    p = paper.mechanisms["b"].design.as_vector()
    for name in ("one", "two"):
        kwargs = dict(config_yaml="x: 1\n", provenance={"fixed": True})
        datasets.write_parquet(tmp_path / f"{name}.parquet", run.columns, **kwargs)
        datasets.write_mcap(tmp_path / f"{name}.mcap", datasets.mcap_frames(run.sweep), p,
                            config_text="y: 2\n", config_name="c.yaml", distal_length=0.03,
                            tool="finger test", **kwargs)
    for ext in ("parquet", "mcap"):
        assert (tmp_path / f"one.{ext}").read_bytes() == (tmp_path / f"two.{ext}").read_bytes()


def test_a_table_written_in_parts_is_the_table_written_whole(paper, tmp_path):
    """A QSM run with its reference, its derived columns computed part by part from its
    rows (``lazy_sweep``) and written one row group per part: the same table, bit for
    bit, as the columns of the eager Sweep written at once."""
    from core.model import api, ksm

    p = paper.mechanisms["a"].design.as_vector()
    grid = api.qsm_grid(paper.sweep.rho0_start, paper.sweep.rho0_stop, 20e-6)
    eager, ref = api.qsm_sweep(p, grid), api.ksm_sweep(p, grid).grid_only()
    lazy = datasets.lazy_sweep("qsm", p, api.qsm_rows(p, grid))
    ref_rows = api.ksm_rows(p, grid)
    lazy_ref = datasets.lazy_sweep("ksm", p, ref_rows[ref_rows[:, ksm.C_EVENT] == 0.0])
    kwargs = dict(config_yaml="x: 1\n", provenance={"fixed": True})
    whole = tmp_path / "whole.parquet"
    datasets.write_parquet(whole, datasets.run_columns(eager, ref), **kwargs)
    parts = tmp_path / "parts.parquet"
    rows = datasets.write_parquet_chunks(
        parts, datasets.run_column_chunks(lazy, lazy_ref, rows=300), **kwargs)
    assert rows == grid.size == 1001
    assert pq.ParquetFile(parts).num_row_groups == 4
    a, b = pq.read_table(whole), pq.read_table(parts)
    assert a.schema.equals(b.schema, check_metadata=True)
    for name in a.column_names:
        assert a[name].to_numpy().tobytes() == b[name].to_numpy().tobytes(), name
    assert not isinstance(lazy.columns, dict) and lazy.columns._derived is None  # never whole


def test_a_part_that_fails_while_written_or_made_stops_the_write(tmp_path):
    """Parts are written in a thread while the next is made: an error in either (a part
    whose schema differs, a part that cannot be made) reaches the caller, after the
    part being written is done and the file closed."""
    import pyarrow as pa

    good = pa.table({"a": np.arange(3.0)})
    with pytest.raises(ValueError, match="schema"):
        datasets.write_tables(tmp_path / "a.parquet", [good, pa.table({"b": np.arange(3)})])

    def parts():
        yield good
        raise RuntimeError("the second part failed")

    path = tmp_path / "b.parquet"
    with pytest.raises(RuntimeError, match="second part"):
        datasets.write_tables(path, parts())
    assert pq.read_table(path)["a"].to_pylist() == [0.0, 1.0, 2.0]  # closed after the first


def test_an_interrupt_while_a_part_is_written_waits_for_it_before_closing(tmp_path, monkeypatch):
    """Ctrl-C (KeyboardInterrupt in the caller's thread) while the thread writes a part,
    raised just after the thread started: the file is closed once that part is written,
    and it holds every part begun (a file closed under the thread crashes the process)."""
    import threading

    import pyarrow as pa

    writing, interrupted = threading.Event(), []
    real_start = datasets._ThreadCall.start

    def start_then_interrupt(call):
        real_start(call)
        if not interrupted:
            interrupted.append(True)
            writing.wait()  # the thread is inside write_table
            raise KeyboardInterrupt

    real_write = pq.ParquetWriter.write_table

    def slow_write(writer, table, *args, **kwargs):
        writing.set()
        time.sleep(0.2)
        return real_write(writer, table, *args, **kwargs)

    monkeypatch.setattr(datasets._ThreadCall, "start", start_then_interrupt)
    monkeypatch.setattr(pq.ParquetWriter, "write_table", slow_write)
    path = tmp_path / "a.parquet"
    with pytest.raises(KeyboardInterrupt):
        datasets.write_tables(path, [pa.table({"a": np.arange(3.0)})] * 2)
    assert pq.read_table(path)["a"].to_pylist() == [0.0, 1.0, 2.0]


def test_an_abandoned_call_that_has_not_begun_never_runs():
    ran = []
    call = datasets._ThreadCall(ran.append, 1)
    call.abandon()  # the interrupt came before the thread began
    call.start()
    call._thread.join()
    assert ran == []


def test_a_long_run_is_held_as_its_rows_only(paper, tmp_path, monkeypatch):
    """What bounds a long run's memory: a QSM run and its KSM reference stay 8 floats a
    row from computation to files (their derived columns are never computed whole),
    and the table goes out one row group of CHUNK_ROWS at a time."""
    monkeypatch.setattr(datasets, "CHUNK_ROWS", 1000)
    out = study_output.sweep_study(paper, tmp_path, mechanisms=["a"], model="qsm", steps=[2e-6])
    run = out.runs[0]
    assert run.rows == 10_001
    for sweep in (run.sweep, run.reference):
        assert isinstance(sweep.columns, datasets.RowColumns) and sweep.columns._derived is None
    file = pq.ParquetFile(tmp_path / "qsm_a_2um.parquet")
    assert file.num_row_groups == 11 and file.metadata.num_rows == 10_001
    assert datasets.read_mcap(tmp_path / "qsm_a_2um.mcap")["metadata"]["finger"]


def test_arrow_arrays_are_made_without_pandas():
    code = ("import sys, numpy as np\nfrom core import datasets\n"
            "t = datasets.arrow_table({'rho0': np.arange(3.0), 'contact_p': np.ones(3, bool), "
            "'variant': np.array(['paper', 'event', 'heun']), 'steps': np.arange(3)}, "
            "config_yaml='', provenance={})\n"
            "assert t.column('variant').to_pylist() == ['paper', 'event', 'heun']\n"
            "assert t.column('contact_p').to_pylist() == [True] * 3\n"
            "print('pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert out.strip() == "False"


def test_step_labels():
    assert [study_plan.step_label(s) for s in (2e-4, 2e-5, 2e-6, 2e-7, 1e-3, 5e-9)] == \
        ["0.2mm", "20um", "2um", "0.2um", "1mm", "5nm"]


# --- output sessions ---------------------------------------------------------
def test_session_discards_everything_on_failure(tmp_path):
    (tmp_path / "old.txt").write_text("earlier run")
    with pytest.raises(RuntimeError):
        with OutputSession(tmp_path, overwrite=True) as session:
            session.claim(["old.txt", "new.txt"])
            session.stage("old.txt").write_text("half")
            session.stage("new.txt").write_text("half")
            raise RuntimeError("model failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]
    assert (tmp_path / "old.txt").read_text() == "earlier run"


def test_session_refuses_to_overwrite_and_merges_manifests(tmp_path):
    with OutputSession(tmp_path) as session:
        session.claim(["a.bin"])
        session.stage("a.bin").write_bytes(b"a")
        session.add("a.bin", {"kind": "ksm"})
        session.commit()
    with pytest.raises(OutputExistsError, match="a.bin: exists already"):
        OutputSession(tmp_path).claim(["a.bin"])
    with OutputSession(tmp_path) as session:
        session.claim(["b.bin"])
        session.stage("b.bin").write_bytes(b"bb")
        session.add("b.bin", {"kind": "qsm"})
        session.commit()
    files = {e["file"]: e for e in read_manifest(tmp_path)["files"]}
    assert set(files) == {"a.bin", "b.bin"}
    assert files["b.bin"]["bytes"] == 2
    assert files["a.bin"]["sha256"] == hashlib.sha256(b"a").hexdigest()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_broken_manifest_is_reported(tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(OutputError, match="manifest.json: not a readable manifest"):
        OutputSession(tmp_path).claim(["x"])


def test_docs_list_every_column_with_its_unit():
    text = (Path(__file__).resolve().parents[1] / "docs" / "datasets.md").read_text()
    for table in (datasets.COLUMNS, datasets.REFERENCE_COLUMNS, datasets.ERROR_COLUMNS):
        for name, (dtype, unit, _) in table.items():
            assert f"| `{name}` | {dtype} | {unit} |" in text, name


def test_a_sweep_that_does_not_keep_its_runs_writes_the_same_tables(paper, written, tmp_path):
    """``keep_runs=False`` (what ``finger sweep`` uses, to hold one run at a time) writes
    the same data and returns no runs."""
    out, _, _ = written
    result = study_output.sweep_study(paper, tmp_path, mechanisms=["a", "b"], model="qsm", steps=[2e-4, 2e-5],
                                 keep_runs=False)
    assert result.runs == []
    names = sorted(e["file"] for e in result.entries if e["file"].endswith(".parquet"))
    assert names == ["qsm_a_0.2mm.parquet", "qsm_a_20um.parquet", "qsm_b_0.2mm.parquet", "qsm_b_20um.parquet"]
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "qsm_a_0.2mm.parquet"),
                                  pd.read_parquet(out / "qsm_a_0.2mm.parquet"))
    kept = runs.run_sweep(paper, ["b"], "qsm", [2e-5])[0]
    np.testing.assert_array_equal(pq.read_table(tmp_path / "qsm_b_20um.parquet")["theta_p"].to_numpy(),
                                  kept.sweep["theta_p"])


def test_installed_versions_are_the_metadata_versions():
    """``core.installed_version`` reads a distribution's version from its dist-info
    folder's name; it must be what importlib.metadata reads from the metadata file."""
    import importlib.metadata

    import core

    for distribution in ("finger", "numba", "numpy", "pyarrow", "PyYAML", "mcap", "click"):
        assert core.installed_version(distribution) == importlib.metadata.version(distribution)
    assert core.installed_version("no-such-distribution-here") is None
