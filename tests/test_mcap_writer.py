"""core.mcap_writer and the MCAP messages of core.datasets: the same bytes as the
reference implementations they replace.

* ``BatchWriter`` against the ``mcap`` package's ``Writer`` given the same calls
  (chunks closed at the same message, indexes, statistics, summary, CRCs);
* the messages of ``write_mcap`` against ``json.dumps`` of each row's document,
  built here value by value from the run's columns, with the drawn points from
  the scalar construction of reading R12 (libm's cos, sin, acos);
* a recording built by worker processes against one built in this process.
"""
from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from core import datasets, runs
from core.config import load_config
from core.mcap_writer import BatchWriter
from core.model import qg2011
from core.model.design import (
    I_B, I_D, I_D1, I_E, I_G, I_H, I_LP, I_M, I_THPC, I_XPC, I_XQC, I_YPC, I_YQC,
)
from core.model.layout import actuator_ground, joint_paths
from tests.test_datasets import PAPER


def _calls(rng, n_channels=3, batches=12):
    """A recording's calls: (channel, log times, sequences, messages) batches of random sizes."""
    out, t = [], 0
    for b in range(batches):
        channel = 1 + b % n_channels
        n = int(rng.integers(1, 60))
        times = t + np.arange(n) * 7
        t = int(times[-1]) + 3
        messages = [bytes(rng.integers(32, 127, int(rng.integers(0, 900)), dtype=np.uint8)) for _ in range(n)]
        out.append((channel, times, np.arange(n) + 1000 * b, messages))
    return out


def _write(writer_cls, calls, **kwargs) -> bytes:
    f = io.BytesIO()
    w = writer_cls(f, **kwargs)
    w.start(profile="", library="finger test")
    for k in range(3):
        sid = w.register_schema(name=f"s{k}", encoding="jsonschema", data=b'{"type": "object"}')
        w.register_channel(topic=f"/t{k}", message_encoding="json", schema_id=sid,
                           metadata={"stride": "1", "k": str(k)})
    for channel, times, sequences, messages in calls:
        if writer_cls is Writer:
            for t, s, m in zip(times.tolist(), sequences.tolist(), messages):
                w.add_message(channel_id=channel, log_time=t, publish_time=t, data=m, sequence=s)
        else:
            w.add_messages(channel, times, sequences, messages)
    w.add_metadata("finger", {"config": "x: 1", "provenance": "{}"})
    w.add_attachment(create_time=0, log_time=0, name="c.yaml", media_type="application/yaml",
                     data=b"x: 1\n")
    w.finish()
    return f.getvalue()


@pytest.mark.parametrize("chunk_size", [1, 2_000, 9_000, 1024 * 1024])
def test_batch_writer_writes_the_bytes_of_the_mcap_package(chunk_size):
    calls = _calls(np.random.default_rng(chunk_size))
    want = _write(Writer, calls, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    got = _write(BatchWriter, calls, chunk_size=chunk_size)
    assert got == want


# --- the messages ---------------------------------------------------------------
def _scalar_points(th_p, th_1, l_q, p, n):
    """The drawn points of one row by reading R12, one float at a time."""
    def unit(a):
        return np.array([math.cos(a), math.sin(a)])

    th_2 = qg2011.four_bar(th_1, p)[0]
    th_q = qg2011.distal_angle(th_2, p)
    lq = l_q if l_q > 0 else qg2011.second_contact_distance(p[I_THPC], p)
    th_a = th_p - math.atan2(p[I_G], p[I_H])
    th_d, th_b = th_a - th_1, th_a + th_2 + math.pi
    pivot = p[I_E] * unit(th_p) + p[I_G] * unit(th_p + 0.5 * math.pi)
    distal = p[I_M] * unit(th_p)
    return {"O": np.zeros(2), "pivot_d": pivot, "distal": distal, "b_c": distal + p[I_B] * unit(th_b),
            "c_d": pivot + p[I_D] * unit(th_d), "attach": pivot - p[I_D1] * unit(th_d),
            "ground": actuator_ground(p), "tip": distal + n * unit(th_p + th_q),
            "x_p": p[I_LP] * unit(th_p), "x_q": distal + lq * unit(th_p + th_q),
            "p_c": np.array([p[I_XPC], p[I_YPC]]), "q_c": np.array([p[I_XQC], p[I_YQC]])}


def _fill(document, values):
    """``document`` with each slot "@name@" replaced by values[name]."""
    if isinstance(document, dict):
        return {k: _fill(v, values) for k, v in document.items()}
    if isinstance(document, list):
        return [_fill(v, values) for v in document]
    if isinstance(document, str) and document.startswith("@") and document.endswith("@"):
        return values[document[1:-1]]
    return document


def _json_value(v):
    v = v.item() if isinstance(v, np.generic) else v
    return None if isinstance(v, float) and not math.isfinite(v) else v


@pytest.fixture(scope="module")
def qsm_run():
    """The paper's QSM at 20 um (1001 rows, three message blocks) with its KSM reference."""
    config = load_config(PAPER)
    return config, runs.run_qsm(config, "a", 2e-5)


def _recording(config, run, tmp_path, name, workers):
    mech = config.mechanisms["a"]
    path = tmp_path / f"{name}.mcap"
    datasets.write_mcap(path, datasets.mcap_frames(run.sweep, run.reference), mech.design.as_vector(),
                        config_yaml="x: 1\n", config_text="x: 1\n", config_name="c.yaml",
                        provenance={"fixed": True}, distal_length=mech.drawing.n, tool="finger test",
                        workers=workers)
    return path


def test_messages_are_json_dumps_of_each_row(qsm_run, tmp_path):
    from mcap.reader import make_reader

    config, run = qsm_run
    p, n = config.mechanisms["a"].design.as_vector(), config.mechanisms["a"].drawing.n
    frames = datasets.mcap_frames(run.sweep, run.reference)
    cols = frames.columns
    with open(_recording(config, run, tmp_path, "one", 1), "rb") as f:
        got = {}
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append(message.data)
    from core.model.points import stiffness_terms_rows
    terms = stiffness_terms_rows(frames.sweep_rows, p)
    period = datasets.log_period_ns(frames.rows)
    names = {0: "no contact", 1: "first contact", 2: "both contacts"}
    dumps = lambda doc: json.dumps(doc, separators=(",", ":")).encode()  # noqa: E731
    assert len(got["/finger/state"]) == len(cols["step_index"]) > 2 * datasets.MCAP_BLOCK
    for i in range(len(cols["step_index"])):
        row = {k: _json_value(np.asarray(v)[i]) for k, v in cols.items()}
        assert got["/finger/state"][i] == dumps(row)
        mats = {**dict(zip(datasets.STIFFNESS_TERMS, terms[i])), "K_M": terms[i].sum(axis=0)}
        stiffness = {"step_index": row["step_index"], "rho0": row["rho0"],
                     **{k: [[_json_value(x) for x in r] for r in m.tolist()] for k, m in mats.items()},
                     "T": [row["T_p"], row["T_1"]]}
        assert got["/finger/stiffness"][i] == dumps(stiffness)
        points = _scalar_points(row["theta_p"], row["theta_1"], row["l_q"], p, n)
        stamp = row["step_index"] * period
        values = {"sec": stamp // 10**9, "nsec": stamp % 10**9,
                  "label": f"rho0 = {row['rho0'] * 1e3:.4f} mm, {names[row['contact_state']]}"}
        for k, xy in points.items():
            values[f"x_{k}"], values[f"y_{k}"] = _json_value(xy[0]), _json_value(xy[1])
        scene = dumps(_fill(datasets.scene_document(), {**values, "color_x_p": "@p@", "color_x_q": "@q@"}))
        for k, needs in (("p", 1), ("q", 2)):  # a marker's colour is json.dumps's own text
            c = (0.1, 0.7, 0.2, 1.0) if row["contact_state"] >= needs else (0.6, 0.6, 0.6, 1.0)
            scene = scene.replace(f'"@{k}@"'.encode(), json.dumps(dict(zip("rgba", c))).encode())
        assert got["/finger/scene"][i] == scene, i


def test_recording_built_by_workers_is_the_same_file(qsm_run, tmp_path):
    config, run = qsm_run
    one = _recording(config, run, tmp_path, "one", 1).read_bytes()
    assert _recording(config, run, tmp_path, "two", 2).read_bytes() == one


def test_literals_keep_signed_zeros_and_write_nan_as_null():
    values = np.array([0.0, -0.0, 1e-05, math.nan, -math.inf, 0.1, 1e16, 0.0])
    assert datasets.literals(values) == ["0.0", "-0.0", "1e-05", "null", "null", "0.1", "1e+16", "0.0"]
    assert datasets.literals(np.array([3, -2], dtype=np.int8)) == ["3", "-2"]
    assert datasets.literals(np.array([True, False])) == ["true", "false"]


def test_joint_paths_are_the_scalar_construction_to_the_bit():
    config = load_config(PAPER)
    p, n = config.mechanisms["a"].design.as_vector(), config.mechanisms["a"].drawing.n
    lo, hi = qg2011.four_bar_workspace(p)
    th_p = np.linspace(0.3, 1.4, 57)
    th_1 = np.linspace(lo - 0.05, hi + 0.05, 57)  # both ends outside the workspace: NaN
    l_q = np.where(np.arange(57) % 3 == 0, 0.0, 0.012)
    paths = joint_paths(th_p, th_1, p, distal_length=n, l_q=l_q)
    for k in range(57):
        want = _scalar_points(th_p[k], th_1[k], l_q[k], p, n)
        for name, xy in want.items():
            assert paths[name][k].tobytes() == np.asarray(xy, dtype=float).tobytes(), (k, name)
    assert np.isnan(paths["b_c"][0]).all() and np.isfinite(paths["b_c"][28]).all()
