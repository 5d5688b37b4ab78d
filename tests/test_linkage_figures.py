"""Drawing any linkage: ``core.model.linkage.layout`` places every point where the
closed-form layout of the paper's finger does, keeps every body rigid along a
sweep, and ``core.report.linkage_figures`` writes figures and a GIF that reopen."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from core.linkage_config import load_linkage_config
from core.linkage_points import body_points, point_index
from core.model import layout as closed_form
from core.model.design import paper_design
from core.model.linkage import api as lapi
from core.model.linkage import layout

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: The paper linkage's points (body.point) and their names in core.model.layout.
PAPER_POINTS = {"phalanx_1.O": "O", "phalanx_1.pivot_d": "pivot_d", "phalanx_1.joint_q": "distal",
                "phalanx_2.b_c": "b_c", "crank.c_d": "c_d", "crank.attach": "attach",
                "ground.actuator_base": "ground"}


@pytest.fixture(scope="module")
def swept():
    """{config stem: (config, compiled first mechanism, KSM rows on the config's grid)}."""
    out = {}
    for stem in ("paper-linkage", "three-phalanx"):
        config = load_linkage_config(CONFIGS / f"{stem}.yaml")
        cl = next(iter(config.mechanisms.values()))
        out[stem] = (config, cl, lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, config.sweep.grid()))
    return out


def test_paper_points_equal_the_closed_form_layout(swept):
    """At the rest pose and along the sweep (every contact state), each point of the paper
    linkage is where core.model.layout.joint_positions puts it, to 1e-12 m."""
    _, cl, rows = swept["paper-linkage"]
    lk, idx, pts = cl.linkage, point_index(cl), body_points(cl)
    p = paper_design("a").as_vector()
    r = layout.split_rows(lk, rows)
    qs = [cl.q_closed] + [r.q[k] for k in np.linspace(0, len(rows) - 1, 7).astype(int)]
    assert {int(s) for s in r.state} == {0, 1, 3}
    for q in qs:
        at = layout.point_positions(lk, q, pts)
        ref = closed_form.joint_positions(q[0], q[1], p)  # psi = (th_p, th_1)
        for name, ref_name in PAPER_POINTS.items():
            np.testing.assert_allclose(at[idx[name]], ref[ref_name], rtol=0, atol=1e-12, err_msg=name)
        # the joints the arrays hold: th_p at O, th_1 at pivot_d, th_2 at the distal joint, ...
        joints = dict(zip(cl.names.joints, layout.joint_positions(lk, q)))
        for joint, ref_name in (("th_p", "O"), ("th_1", "pivot_d"), ("th_2", "distal"), ("th_3", "b_c"),
                                ("th_4", "c_d")):
            np.testing.assert_allclose(joints[joint], ref[ref_name], rtol=0, atol=1e-12, err_msg=joint)
        ends = layout.spring_ends(lk, q)[cl.names.springs.index("actuator")]
        np.testing.assert_allclose(ends, [ref["ground"], ref["attach"]], rtol=0, atol=1e-12)


@pytest.mark.parametrize("stem", ["paper-linkage", "three-phalanx"])
def test_bodies_stay_rigid_and_loops_closed_along_the_sweep(swept, stem):
    """Every pair of points of a body keeps its distance (1e-12 m), every cut joint's two
    points coincide, and every joint sits on both of its bodies' points."""
    _, cl, rows = swept[stem]
    lk, pts = cl.linkage, body_points(cl)
    r = layout.split_rows(lk, rows)
    ref = layout.point_positions(lk, cl.q_closed, pts)
    for q in r.q:
        at = layout.point_positions(lk, q, pts)
        for b, named in pts.items():
            for a, c in itertools.combinations(named, 2):
                d0 = np.hypot(*(ref[(b, a)] - ref[(b, c)]))
                assert abs(np.hypot(*(at[(b, a)] - at[(b, c)])) - d0) < 1e-12, (b, a, c)
        assert np.all(layout.closure_gaps(lk, q) < 1e-12)
        f = layout.frame(lk, q, pts)
        for j in range(lk.tj_parent.shape[0]):
            child = layout.to_base(f.theta, f.origin, lk.tj_child[j], lk.tj_cpt[j])
            np.testing.assert_allclose(f.joints[j], child, rtol=0, atol=1e-12)


def test_established_contacts_act_at_the_object_point_when_established(swept):
    """At the event row where a stick contact is first established, it acts at the object
    point itself (the material point is frozen there); the frame's flags are the mask's bits."""
    _, cl, rows = swept["three-phalanx"]
    lk, pts = cl.linkage, body_points(cl)
    r = layout.split_rows(lk, rows)
    C = lk.ct_body.shape[0]
    for k in np.flatnonzero(r.event):
        f = layout.row_frame(lk, r, int(k), pts)
        assert list(f.established) == [bool((r.state[k] >> c) & 1) for c in range(C)]
        assert np.all(np.isnan(f.contact[~f.established])) and np.all(np.isfinite(f.contact[f.established]))
    for c in range(C):
        k = int(np.argmax((r.state >> c) & 1))  # first row with contact c established
        assert r.event[k]
        np.testing.assert_allclose(layout.row_frame(lk, r, k, pts).contact[c], lk.ct_anchor[c], rtol=0, atol=1e-12)


def test_phalanx_angles_of_the_paper_linkage_are_th_p_and_th_q(swept):
    _, cl, rows = swept["paper-linkage"]
    from core.model.qg2011 import distal_angle
    p = paper_design("a").as_vector()
    for q in layout.split_rows(cl.linkage, rows).q[::10]:
        np.testing.assert_allclose(layout.phalanx_angles(cl.linkage, q), [q[0], distal_angle(q[2], p)],
                                   rtol=0, atol=1e-12)


def test_hull_order_is_counter_clockwise_and_drops_inner_points():
    pts = np.array([[0, 0], [2, 0], [1, 0.5], [2, 2], [0, 2]], float)
    order = layout.hull_order(pts)
    assert sorted(order.tolist()) == [0, 1, 3, 4]
    x, y = pts[order].T
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(4.0)
    assert layout.hull_order(pts[:2]).tolist() == [0, 1]


def _png_ok(path: Path) -> None:
    assert path.stat().st_size > 0
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 100 and im.size[1] > 100


@pytest.mark.image
@pytest.mark.parametrize("stem", ["paper-linkage", "three-phalanx"])
def test_figures_are_written_and_reopen(swept, stem, tmp_path):
    from core.report import linkage_figures as LF

    _, cl, rows = swept[stem]
    r = layout.split_rows(cl.linkage, rows)
    k = len(rows) - 1
    fig = LF.plot_linkage(cl, r.q[k], state_mask=int(r.state[k]), contact_pt=r.contact_pt[k], title=stem)
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0 and ax.get_xlabel() == "x [mm]" and ax.get_ylabel() == "y [mm]"
    labels = {t.get_text() for t in ax.texts}
    assert {b.replace("_", " ") for b in cl.names.phalanges} <= labels
    fig.savefig(tmp_path / "pose.png", dpi=60)
    LF.plt.close(fig)
    _png_ok(tmp_path / "pose.png")
    fig = LF.plot_closing_sequence(cl, rows)
    assert "[" in fig.axes[0].get_xlabel() and "[rad]" in fig.axes[0].get_ylabel()
    fig.savefig(tmp_path / "closing.png", dpi=60)
    LF.plt.close(fig)
    _png_ok(tmp_path / "closing.png")
    gif = LF.animate_linkage(cl, rows, tmp_path / "sweep.gif", frames=12, dpi=40)
    with Image.open(gif) as im:
        assert 2 <= im.n_frames <= 12


@pytest.mark.image
def test_frame_rows_are_bounded_and_keep_every_event():
    event = np.zeros(500, bool)
    event[[7, 8, 9, 250, 251, 499]] = True
    from core.report.linkage_figures import frame_rows

    rows = frame_rows(event, 10)
    assert rows.size <= 10 and rows[0] == 0 and rows[-1] == 499
    assert set(np.flatnonzero(event)) <= set(rows.tolist())


@pytest.mark.image
def test_command_line_draws_rest_and_end_of_sweep(tmp_path):
    from core.report.linkage_figures import main

    out, closing = tmp_path / "three.png", tmp_path / "closing.png"
    assert main([str(CONFIGS / "three-phalanx.yaml"), str(out), "--closing", str(closing)]) == 0
    _png_ok(out)
    _png_ok(closing)


def test_docs_name_every_key_of_the_format_and_show_every_drawing():
    """docs/linkage.md documents each key core/linkage_config.py accepts, and every
    drawing it shows is in docs/."""
    import re

    from core import linkage_config as lc

    docs = CONFIGS.parent / "docs"
    text = (docs / "linkage.md").read_text(encoding="utf-8")
    keys = {*lc._TOP_KEYS, *lc._LINKAGE_KEYS, *lc._JOINT_KEYS, *lc._SPRING_KEYS, *lc._CONTACT_KEYS,
            *lc._ACTUATOR_KEYS, *itertools.chain(*lc._ACTUATOR_KEYS.values()), *lc.la.CONTACT_MODELS}
    assert {k for k in keys if f"`{k}`" not in text} == set()
    assert {c for c, _ in lc.COMMANDS.values() if f"`{c}`" not in text} == set()
    images = re.findall(r"\]\(([^)]+\.png)\)", text)
    assert len(images) == 4 and all((docs / i).stat().st_size > 0 for i in images)
