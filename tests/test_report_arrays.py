"""The report's figures drawn from whole arrays and in two processes: the same as
point by point and in one.

* Fig. 5's contact-state map against ``qg2011.state_of_angles`` at every grid point;
* the pages of ``build.PagedFigures`` (each saved after its figure's PNG and SVG,
  held while an earlier page is missing) against pages saved right after each
  figure's PNG, in order: the same bytes.
"""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_pdf import PdfPages

from core import runs
from core.config import load_config
from core.model import qg2011
from core.model.design import I_THPC, paper_design
from core.report import build, figures as F
from tests.test_datasets import PAPER


@pytest.fixture(scope="module")
def ksm_runs():
    config = load_config(PAPER)
    return {m: runs.run_ksm(config, m).sweep for m in ("a", "d")}


def test_contact_state_map_is_state_of_angles_at_every_point():
    p = paper_design("a").as_vector()
    th_pc = p[I_THPC]
    # around the contact point, and far enough for th_q - th_qc to wrap through +-pi
    X, Y = np.meshgrid(np.linspace(th_pc - 0.3, th_pc + 0.3, 61), np.linspace(-3.5, 3.5, 71))
    got = F.contact_state_map(X, Y, p)
    want = np.array([[qg2011.state_of_angles(x, y, p) for x, y in zip(xs, ys)] for xs, ys in zip(X, Y)])
    assert got.shape == X.shape
    np.testing.assert_array_equal(got, want)
    assert set(np.unique(got)) == {0, 1, 2}


def test_pages_held_for_their_turn_are_the_pages_saved_after_each_png(ksm_runs, tmp_path):
    p = paper_design("a").as_vector()
    makers = {"fig4": lambda: F.plot_fig4(ksm_runs["a"]), "fig5": lambda: F.plot_fig5(ksm_runs, p, resolution=60)}
    with PdfPages(tmp_path / "one.pdf", metadata={"Title": "finger report figures", "CreationDate": None}) as pdf:
        for stem, make in makers.items():
            fig = make()
            fig.savefig(tmp_path / f"{stem}.png", dpi=build.FIGURE_DPI)
            fig.set_layout_engine("none")
            pdf.savefig(fig)
            F.close(fig)
    paged_dir = tmp_path / "paged"
    paged_dir.mkdir()
    with build.PagedFigures(paged_dir, makers) as paged:
        paged.write("fig5", makers["fig5"]())  # held until fig4's page is written
        paged.write("fig4", makers["fig4"]())
    assert (paged_dir / build.PDF_NAME).read_bytes() == (tmp_path / "one.pdf").read_bytes()
