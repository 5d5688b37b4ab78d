"""Datasets of a linkage run: a Parquet table of named columns and an MCAP recording.

The same containers as ``core.datasets`` (its metadata keys, log-time rule,
frame decimation and ``foxglove.SceneUpdate`` schema), for columns that are
named from the linkage description: each field's metadata holds its ``unit``
and ``description``; the schema metadata the resolved config, the provenance
and (KSM runs) the design diagnostics.

MCAP channels: ``/finger/state`` (``finger.State``: the row) and
``/finger/scene`` (``foxglove.SceneUpdate``: every body drawn as segments
between its points, the joints, and the object points, red until their
contact is established, then green).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa

from core.datasets import (
    FRAME_ID, TOPIC_SCENE, TOPIC_STATE, described_table, frame_rows, log_period_ns,
    scene_update_schema, write_tables,
)

_BODY, _PHALANX, _JOINT = (0.4, 0.4, 0.45, 1.0), (0.2, 0.35, 0.7, 1.0), (0.1, 0.1, 0.1, 1.0)
_OPEN, _TOUCH = (0.85, 0.15, 0.15, 1.0), (0.1, 0.7, 0.2, 1.0)


def _arrow_type(values: np.ndarray) -> pa.DataType:
    kind = np.asarray(values).dtype.kind
    if kind in "US":
        return pa.string()
    return pa.bool_() if kind == "b" else (pa.int64() if kind in "iu" else pa.float64())


def write_linkage_parquet(path, columns: dict, *, config_yaml: str, provenance: dict,
                          diagnostics: dict | None = None) -> int:
    """Write ``columns`` (name -> (values, unit, description)) as Parquet; returns the rows."""
    described = {name: (values, _arrow_type(values), unit, description)
                 for name, (values, unit, description) in columns.items()}
    return write_tables(path, [described_table(described, config_yaml=config_yaml,
                                               provenance=provenance, diagnostics=diagnostics)])


def _json_type(values) -> object:
    kind = np.asarray(values).dtype.kind
    return "boolean" if kind == "b" else ("integer" if kind in "iu" else ["number", "null"])


def state_schema(columns: dict) -> dict:
    props = {name: {"type": _json_type(v), "description": f"{d} [{u}]"} for name, (v, u, d) in columns.items()}
    return {"title": "finger.State", "type": "object", "properties": props,
            "required": list(columns), "additionalProperties": False}


def _value(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def body_positions(cl, q: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Base-frame position [m] of every named point of every body at the configuration q."""
    from core.model.linkage.arrays import new_work
    from core.model.linkage.entry import pose

    lk = cl.linkage
    wk = new_work(lk)
    wk.q[:] = q
    pose(lk, wk)
    out = {}
    for b, name in enumerate(cl.names.bodies):
        c, s = math.cos(wk.theta[b]), math.sin(wk.theta[b])
        R = np.array([[c, -s], [s, c]])
        out[name] = {p: wk.origin[b] + R @ xy for p, xy in cl.body_points[name].items()}
    return out


def _vec(xy) -> dict:
    return {"x": float(xy[0]), "y": float(xy[1]), "z": 0.0}


def _color(c) -> dict:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def scene_message(cl, q: np.ndarray, state: int, t_ns: int, label: str) -> dict:
    """The ``foxglove.SceneUpdate`` of one row: bodies, joints, object points."""
    pos = body_positions(cl, q)
    lines, spheres = [], []
    for name, pts in pos.items():
        names = list(pts)
        segs = []
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                segs += [_vec(pts[a]), _vec(pts[b])]
        if segs and name != "ground":
            color = _PHALANX if name in cl.names.phalanges else _BODY
            lines.append({"type": 2, "pose": _IDENTITY, "thickness": 0.0015, "scale_invariant": False,
                          "points": segs, "color": _color(color), "colors": [], "indices": []})
        for xy in pts.values():
            spheres.append({"pose": {"position": _vec(xy), "orientation": _IDENTITY["orientation"]},
                            "size": {"x": 0.002, "y": 0.002, "z": 0.002}, "color": _color(_JOINT)})
    lk = cl.linkage
    for c in range(lk.ct_body.shape[0]):
        color = _TOUCH if state >> c & 1 else _OPEN
        spheres.append({"pose": {"position": _vec(lk.ct_anchor[c]), "orientation": _IDENTITY["orientation"]},
                        "size": {"x": 0.004, "y": 0.004, "z": 0.004}, "color": _color(color)})
    stamp = {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}
    text = {"pose": {"position": {"x": 0.0, "y": -0.01, "z": 0.0}, "orientation": _IDENTITY["orientation"]},
            "billboard": True, "font_size": 14.0, "scale_invariant": True, "color": _color(_JOINT),
            "text": label}
    entity = {"timestamp": stamp, "frame_id": FRAME_ID, "id": "finger", "lifetime": {"sec": 0, "nsec": 0},
              "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": spheres,
              "cylinders": [], "lines": lines, "triangles": [], "texts": [text], "models": []}
    return {"deletions": [], "entities": [entity]}


def write_linkage_mcap(path, cfg, cl, run, *, config_yaml: str, provenance: dict) -> dict:
    """Write one linkage run as an MCAP recording; returns what was recorded."""
    from mcap.writer import CompressionType, Writer

    from core.linkage_study import format_command
    from core.model.linkage.ksm import R_Q
    from core.study_output import tool_version

    cols = run.columns
    n = len(run)
    rows, stride = frame_rows(cols["is_event"][0])
    period = log_period_ns(n)
    m = cl.linkage.tj_parent.shape[0]
    info = {"stride": stride, "log_period_ns": period, "rows": n, "frames": int(rows.size),
            "topics": [TOPIC_STATE, TOPIC_SCENE]}
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"finger {tool_version()}")
        channels = {}
        for topic, name, schema in ((TOPIC_STATE, "finger.State", state_schema(cols)),
                                    (TOPIC_SCENE, "foxglove.SceneUpdate", scene_update_schema())):
            sid = writer.register_schema(name=name, encoding="jsonschema",
                                         data=json.dumps(schema, sort_keys=True).encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                                      metadata={"stride": str(stride), "log_period_ns": str(period)})
        state = cols["contact_state"][0]
        command = cols[cfg.command][0]
        for i in rows.tolist():
            t = i * period
            msg = {k: _value(v[0][i]) for k, v in cols.items()}
            writer.add_message(channel_id=channels[TOPIC_STATE], log_time=t, publish_time=t,
                               data=json.dumps(msg).encode(), sequence=i)
            label = f"{format_command(cfg, float(command[i]))}, contacts {int(state[i]):b}"
            scene = scene_message(cl, run.rows[i, R_Q:R_Q + m], int(state[i]), t, label)
            writer.add_message(channel_id=channels[TOPIC_SCENE], log_time=t, publish_time=t,
                               data=json.dumps(scene).encode(), sequence=i)
        record = {"config": config_yaml, "provenance": json.dumps(provenance, sort_keys=True),
                  "recording": json.dumps(info, sort_keys=True)}
        if run.diagnostics is not None:
            record["diagnostics"] = json.dumps(run.diagnostics, sort_keys=True)
        writer.add_metadata("finger", record)
        writer.add_attachment(create_time=0, log_time=0, name=cfg.path.name,
                              media_type="application/yaml", data=cfg.text.encode())
        writer.finish()
    return info
