"""How the report's files are drawn: a GIF blitted frame by frame against one drawn
in full for every frame (matplotlib's PillowWriter), and ``build.PagedFigures``, the
PNG, SVG and PDF page of each figure from one figure object, its pages in order
whatever the order the figures are drawn in."""
from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.animation import PillowWriter
from PIL import Image

from core import runs
from core.config import load_config
from core.report import build, figures as F
from tests.test_datasets import PAPER

pytestmark = pytest.mark.image


@pytest.fixture(scope="module")
def paper_a():
    """(KSM sweep of mechanism a as a table, its design vector, its drawn distal length [m])."""
    import pandas as pd

    config = load_config(PAPER)
    sweep = runs.run_ksm(config, "a").sweep
    return pd.DataFrame(sweep.columns), sweep.design, config.mechanisms["a"].drawing.n


def _full_draw_gif(animation, path, fps, dpi) -> None:
    """The GIF of ``animation`` with every frame drawn in full (PillowWriter.grab_frame)."""
    fig, _, each_frame = animation
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for _ in each_frame:
            writer.grab_frame()
    F.close(fig)


def _gif(path):
    """(RGB frames as float arrays, each frame's duration [ms], loop count) of a GIF."""
    frames, durations = [], []
    with Image.open(path) as im:
        loop = im.info.get("loop")
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), dtype=float))
            durations.append(im.info["duration"])
    return frames, durations, loop


def assert_gifs_match(blitted, full) -> None:
    """Same frames, timing and loop; the first and last frames within a small pixel
    difference (the two palettes; the moving artists above the grid and the spines)."""
    got, want = _gif(blitted), _gif(full)
    assert len(got[0]) == len(want[0]) >= 10
    assert got[1] == want[1] and got[2] == want[2] == 0
    for k in (0, -1):
        a, b = got[0][k], want[0][k]
        assert a.shape == b.shape
        diff = np.abs(a - b).max(axis=2)
        assert diff.mean() < 3.0, (k, diff.mean())  # of 255 levels
        assert np.mean(diff > 64) < 0.005, (k, np.mean(diff > 64))
    # the frames do move: the last is not the first
    assert np.abs(got[0][0] - got[0][-1]).max(axis=2).mean() > 3 * np.abs(got[0][-1] - want[0][-1]).max(axis=2).mean()


def test_grasp_gif_blitted_matches_a_full_draw_of_every_frame(paper_a, tmp_path):
    sweep, p, distal = paper_a
    F.animate_grasp(sweep, p, tmp_path / "blitted.gif", distal_length=distal, frames=16)
    _full_draw_gif(F.grasp_animation(sweep, p, distal_length=distal, frames=16), tmp_path / "full.gif", 10, 64)
    assert_gifs_match(tmp_path / "blitted.gif", tmp_path / "full.gif")
    with Image.open(tmp_path / "blitted.gif") as im:
        assert im.n_frames == len(F.animation_rows(sweep, 16)) and im.info["duration"] == 100


def test_linkage_gif_blitted_matches_a_full_draw_of_every_frame(tmp_path):
    from core.linkage_config import load_linkage_config
    from core.report import linkage_figures as LF

    config = load_linkage_config(PAPER.parent / "three-phalanx.yaml")
    cl = next(iter(config.mechanisms.values()))
    rows = LF.sweep_rows(config, cl)
    LF.animate_linkage(cl, rows, tmp_path / "blitted.gif", frames=12, dpi=48)
    _full_draw_gif(LF.linkage_animation(cl, rows, frames=12), tmp_path / "full.gif", 10, 48)
    assert_gifs_match(tmp_path / "blitted.gif", tmp_path / "full.gif")


def test_redrawn_layer_keeps_what_lay_above_a_moving_artist():
    fig, ax = F.plt.subplots()
    below, = ax.plot([0, 1], [0, 1], zorder=1)
    moving, = ax.plot([0, 1], [1, 0], zorder=2)
    above, = ax.plot([0, 1], [0.5, 0.5], zorder=4)
    title = ax.set_title("t")
    layer = F.redrawn_layer([moving, title])
    assert layer[0] is moving and above in layer and title in layer and below not in layer
    assert [a.get_zorder() for a in layer] == sorted(a.get_zorder() for a in layer)
    F.close(fig)


def _pdf_pages(path) -> list[tuple[float, float]]:
    """(width, height) [pt] of each page of a PDF written by matplotlib, in page order."""
    pdf = path.read_bytes()
    kids = re.search(rb"/Kids\s*\[([^\]]*)\]", pdf).group(1)
    sizes = []
    for obj in re.findall(rb"(\d+)\s+0\s+R", kids):
        body = re.search(rb"\n" + obj + rb"\s+0\s+obj(.*?)endobj", pdf, re.S).group(1)
        box = re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", body).group(1).split()
        sizes.append((float(box[2]), float(box[3])))
    return sizes


def _sized(w, h):
    return lambda: F.plt.figure(figsize=(w, h), layout="constrained")


def test_paged_figures_writes_pages_in_page_order_whatever_the_drawing_order(tmp_path):
    makers = {"a": _sized(2, 1), "b": _sized(3, 1), "c": _sized(4, 1), "d": _sized(5, 1)}
    with build.PagedFigures(tmp_path, ["a", "b", "c"]) as paged:
        paged.write("c", makers["c"]())  # before its turn: held
        paged.write("b", makers["b"]())
        assert paged.written == {"b", "c"} and paged.paged == 0
        build.write_figures(makers, paged)  # draws a and d only
    assert _pdf_pages(tmp_path / build.PDF_NAME) == [(144.0, 72.0), (216.0, 72.0), (288.0, 72.0), (360.0, 72.0)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [build.PDF_NAME, *(f"{s}.{e}" for s in "abcd" for e in ("png", "svg"))])


def test_paged_figures_refuses_a_missing_page_and_a_reordering(tmp_path):
    with pytest.raises(RuntimeError, match=r"no figure for pages \['b'\]"):
        with build.PagedFigures(tmp_path, ["a", "b"]) as paged:
            paged.write("a", _sized(2, 1)())
    with build.PagedFigures(tmp_path, ["a"]) as paged:
        with pytest.raises(ValueError, match="does not continue"):
            paged.expect(["b", "a"])
        paged.write("a", _sized(2, 1)())


def test_report_pages_are_the_figures_in_page_order_at_their_sizes(paper_a, tmp_path):
    """The paper's KSM figures: one page each, in order, of the figure's own size."""
    sweep, p, distal = paper_a
    makers = build.ksm_figure_makers({"a": sweep}, {"a": p}, "a", distal)
    del makers["fig5"]  # the slowest to draw; its page is checked in test_report_arrays
    sizes = []
    for make in makers.values():
        fig = make()
        sizes.append(tuple(72.0 * fig.get_size_inches()))
        F.close(fig)
    with build.PagedFigures(tmp_path, makers) as paged:
        build.write_figures(makers, paged)
    np.testing.assert_allclose(_pdf_pages(tmp_path / build.PDF_NAME), sizes, rtol=0, atol=1e-3)
