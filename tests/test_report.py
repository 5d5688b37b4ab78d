"""``finger report``: it builds from a clean folder, every file it names exists, and
every number it quotes equals what the datasets hold (recomputed here from the
Parquet files, independently of core.report)."""
from __future__ import annotations

import json
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from core.config import load_config
from core.model import qg2011
from core.model.design import I_THPC
from core.output import STAGE_PREFIX, read_manifest
from core.report import build, figures, tables
from tests.validation_run import check_section, validate_into

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
#: The fast suite's study: the paper's config with its two largest QSM steps only.
FAST_STEPS = ["0.2 mm", "20 um"]


def small_config(folder: Path, **changes) -> Path:
    """The paper's config with fewer QSM steps (and ``changes`` to stiffness of mechanism a)."""
    data = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
    data["qsm"]["steps"] = FAST_STEPS
    for key, value in changes.items():
        data["mechanisms"]["a"]["stiffness"][key] = value
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One report built from a clean output folder; the progress labels it reported."""
    root = tmp_path_factory.mktemp("report")
    config = small_config(root)
    out = root / "out"
    labels = []
    validated = validate_into(config, out)  # MuJoCo's comparison: the page's section
    page = build.build_report(config, out, progress=labels.append)
    return {"config": config, "out": out, "page": page, "labels": labels, "validated": validated,
            "html": page.read_text(encoding="utf-8"),
            "facts": json.loads((page.parent / "facts.json").read_text(encoding="utf-8"))}


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]


def test_the_mujoco_section_quotes_the_validate_files(built):
    if not built["validated"]:
        pytest.skip("mujoco not installed: pip install finger[mujoco]")
    check_section(built["out"], load_config(built["config"]).mechanisms, built["html"], built["facts"])


def test_report_files_exist_and_are_not_empty(built):
    folder = built["page"].parent
    assert built["page"] == built["out"] / "report" / "index.html"
    stems = build.page_figures(load_config(built["config"]), built["out"])
    # the paper's config asks for the QSM variants (report.variants); no design map here;
    # MuJoCo's comparison when it ran (finger validate, the mujoco extra)
    validation = {"validation"} if built["validated"] else set()
    assert set(stems) == set(build.FIGURES) | set(build.VARIANT_FIGURES) | validation
    for stem in stems:
        for ext, magic in (("png", b"\x89PNG"), ("svg", b"<?xml")):
            data = (folder / f"{stem}.{ext}").read_bytes()
            assert data.startswith(magic) and len(data) > 5000, (stem, ext)
    pdf = (folder / "figures.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and len(re.findall(rb"/Type\s*/Page\b", pdf)) == len(stems)
    from PIL import Image
    ksm_a = pd.read_parquet(built["out"] / "ksm_a.parquet")
    with Image.open(folder / "grasp.gif") as gif:  # every 100 ms, looped
        assert gif.n_frames == len(figures.animation_rows(ksm_a, 60)) >= 60
        assert gif.info["duration"] == 100 and gif.info["loop"] == 0
    assert not [p for p in built["out"].iterdir()
                if ".tmp-" in p.name or ".old-" in p.name or p.name.startswith(STAGE_PREFIX)]


def test_html_references_only_files_that_exist(built):
    parser = _Refs()
    parser.feed(built["html"])
    assert len(parser.refs) >= 2 * (len(build.FIGURES) + len(build.VARIANT_FIGURES)) + 3
    for ref in parser.refs:
        assert "://" not in ref and not ref.startswith("/"), ref  # offline, relative
        assert (built["page"].parent / ref).is_file(), ref


def test_studies_ran_and_are_listed_in_the_manifest(built):
    cfg = load_config(built["config"])
    files = {e["file"]: e for e in read_manifest(built["out"])["files"]}
    for name in cfg.mechanisms:
        assert files[f"ksm_{name}.parquet"]["config_sha256"] == cfg.sha256
    for label in ("0.2mm", "20um"):
        assert files[f"qsm_a_{label}.parquet"]["kind"] == "qsm"
    assert {"ksm_a", "qsm_a_0.2mm", "read datasets", "fig4", "index.html"} <= set(built["labels"])
    # a fresh folder has no finger validate files: the built one has the MuJoCo figure more
    assert len(built["labels"]) == (build.planned_steps(cfg, built["out"].parent / "nowhere")
                                    + int(built["validated"]))


def read(built, name):
    return pd.read_parquet(built["out"] / name)


def test_every_fact_is_quoted_and_fig4_facts_equal_the_dataset(built):
    html = built["html"]
    facts = built["facts"]
    for name, fact in facts.items():
        assert fact["text"] in html, name
    df = read(built, "ksm_a.parquet")
    state = df["contact_state"].to_numpy()
    free = state == 0
    first = int(np.flatnonzero(state == 1)[0])
    second = int(np.flatnonzero(state == 2)[0])
    want = {
        "fig4.first_contact_rho0": (df["rho0"][first] * 1e3, ".3f"),
        "fig4.second_contact_rho0": (df["rho0"][second] * 1e3, ".3f"),
        "fig4.free_max_rho_gap": (np.abs(df["rho"] - df["rho0"])[free].max() * 1e3, ".1e"),
        "fig4.end_rho_gap": ((df["rho0"].iloc[-1] - df["rho"].iloc[-1]) * 1e3, ".3f"),
        "fig4.end_actuator_force": (-df["tau_rho"].iloc[-1], ".3f"),
    }
    for name, (value, spec) in want.items():
        assert facts[name]["text"].split()[0] == format(value, spec), name
    # th_p at the first contact is th_pc (the event is located on th_p = th_pc)
    p = load_config(built["config"]).mechanisms["a"].design.as_vector()
    assert abs(df["theta_p"][first] - p[I_THPC]) < 1e-9
    assert facts["fig4.first_theta_p_dev"]["value"] == pytest.approx(
        np.abs(df["theta_p"][state == 1] - p[I_THPC]).max(), rel=1e-12)
    # the paper's description: rho = rho0 before the first contact, to far better than a micrometre
    assert facts["fig4.free_max_rho_gap"]["value"] < 1e-9


def test_fig6_facts_equal_the_qsm_datasets(built):
    facts = built["facts"]
    for label in ("0.2mm", "20um"):
        q = read(built, f"qsm_a_{label}.parquet")
        err = np.abs(q["theta_p"] - q["ksm_theta_p"]).to_numpy()
        assert facts[f"fig6.{label}.final"]["text"] == f"{err[-1]:.2e} rad"
        assert facts[f"fig6.{label}.max"]["text"] == f"{err.max():.2e} rad"
        assert facts[f"fig6.{label}.steps"]["text"] == str(len(q) - 1)
    summary = read(built, "error_a.parquet")
    big = summary.loc[summary["step"] == summary["step"].max()]
    assert facts["fig6.0.2mm.final"]["value"] == pytest.approx(float(big["final_abs_err_theta_p"].iloc[0]), rel=1e-12)
    assert facts["fig6.ratio_min"]["value"] > 3  # the QSM error shrinks with the step


def test_event_and_timing_tables_equal_the_datasets(built):
    html = built["html"]
    cells = set(re.findall(r"<td>([^<]*)</td>", html))
    for name in "abcd":
        df = read(built, f"ksm_{name}.parquet")
        for i in list(np.flatnonzero(df["is_event"].to_numpy())) + [len(df) - 1]:
            for value, spec in ((df["rho0"][i] * 1e3, ".3f"), (df["theta_p"][i], ".4f"),
                                (df["theta_q"][i], ".4f"), (df["rho"][i] * 1e3, ".3f"),
                                (df["f_nq"][i], ".4f"), (df["tau_rho"][i], ".4f")):
                assert tables.fmt(value, spec) in cells, (name, i, value)
    for e in read_manifest(built["out"])["files"]:
        # the timing table holds the KSM and the paper's QSM; the variants have their own table
        if (e["file"].endswith(".parquet") and e.get("kind") in ("ksm", "qsm")
                and e.get("variant", "paper") == "paper"):
            assert f"{e['timings']['wall_s'] * 1e3:.2f} ms" in cells, e["file"]


def test_margins_table_flags_only_negative_margins(built):
    html = built["html"]
    flagged = len(re.findall(r'<tr class="flag">', html))
    negative = 0
    for name in "abcd":
        df = read(built, f"ksm_{name}.parquet")
        for c in ("margin_p", "margin_q"):
            m = df[c].to_numpy()
            negative += bool(np.any(m[np.isfinite(m)] < -tables.EJECTION_TOL_N))
    assert flagged == negative


def test_paper_vs_tool_lists_every_erratum_and_computed_values(built):
    html = built["html"]
    errata = tables.read_errata(Path(__file__).resolve().parents[1] / "docs" / "errata.md")
    for e in errata:
        assert f"<td>{e['id']}</td>" in html
    # the readings without an erratum, by their IDs in docs/reading.md, which the note names
    headings = re.findall(r"^### (R\d+)$", (Path(__file__).resolve().parents[1] / "docs" / "reading.md")
                          .read_text(encoding="utf-8"), re.M)
    for rid in ("R5", "R6", "R9", "R12 (φ)"):
        assert f"<td>{rid}</td>" in html and rid.split()[0] in headings
    assert "R1.. are the readings of docs/reading.md" in html
    p = load_config(built["config"]).mechanisms["a"].design.as_vector()
    lo, hi = qg2011.four_bar_workspace(p)
    assert f"{lo:.4f} ≤ θ1 ≤ {hi:.4f} rad" in html and "0.9818 ≤ θ1 ≤ 1.8177 rad" in html
    closure = qg2011.four_bar(np.pi / 2, p)
    assert f"{1.437 - closure[0]:+.4f}" in html
    assert built["facts"]["paper.layout_rho_dev"]["value"] < 1e-15


def test_cli_report_reuses_the_studies(built):
    """`finger report CONFIG -o DIR` a second time: the studies are read back, not rerun."""
    from cli.main import main

    before = {e["file"]: e["sha256"] for e in read_manifest(built["out"])["files"]}
    result = CliRunner().invoke(main, ["report", str(built["config"]), "-o", str(built["out"])])
    assert result.exit_code == 0, result.output
    assert str(built["out"] / "report" / "index.html") in result.output
    after = {e["file"]: e["sha256"] for e in read_manifest(built["out"])["files"]}
    assert after == before
    assert built["html"].count("<td>reused</td>") == 0  # the first build computed everything
    page = (built["out"] / "report" / "index.html").read_text(encoding="utf-8")
    assert page.count("<td>reused</td>") == len([f for f in before if f.endswith(".parquet")])
    cfg = load_config(built["config"])
    assert build.planned_steps(cfg, built["out"]) == len(build.report_stages(cfg, built["out"]))


def test_another_config_does_not_overwrite_without_permission(built, tmp_path):
    from core.output import OutputExistsError

    other = small_config(tmp_path, k_1="2 N*mm/rad")
    with pytest.raises(OutputExistsError):
        build.build_report(other, built["out"])
    assert (built["out"] / "report" / "index.html").is_file()  # the earlier report is intact


def test_cli_report_bad_config_is_one_line_exit_2(tmp_path):
    from cli.main import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("finger: [1, 2\n", encoding="utf-8")
    result = CliRunner().invoke(main, ["report", str(bad), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "bad.yaml" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out" / "report").exists()


# --- beyond the paper: QSM variants, design diagnostics, design map --------------
def _cells(html: str) -> set:
    return set(re.findall(r"<td>([^<]*)</td>", html))


def test_variant_section_quotes_the_variant_summary(built):
    """The two variant figures exist, and every number of the sentence and the table
    equals variants_a.parquet (its columns, and its measured times in the provenance)."""
    from core.datasets import parquet_units, variant_records
    from core.report import variant_figures

    folder, facts, html = built["page"].parent, built["facts"], built["html"]
    assert '<img src="variants_step.png"' in html and '<img src="variants_time.png"' in html
    path = built["out"] / "variants_a.parquet"
    # the report keeps the variants' summary; their own runs are finger error-study's
    assert not list(built["out"].glob("qsm_a_*_event*")) and (built["out"] / "qsm_a_0.2mm.parquet").is_file()
    table = pd.read_parquet(path)
    assert sorted(set(table["variant"])) == sorted(["paper", "event", "corrector", "heun", "event+corrector"])
    assert parquet_units(path)["max_error_theta_p_rad"] == "rad"
    records = variant_records(path)
    at = {(r["variant"], r["step_m"]): r for r in records}
    ec, paper = at[("event+corrector", 2e-4)], at[("paper", 2e-4)]
    assert facts["variants.target.max_error"]["text"] == f"{ec['max_error_theta_p_rad']:.2e} rad"
    assert facts["variants.target.paper_max_error"]["text"] == f"{paper['max_error_theta_p_rad']:.2e} rad"
    assert facts["variants.target.cost_ratio"]["text"] == f"{ec['cost_ratio_to_paper']:.2f}"
    ratio = ec["time_per_step_s"] / paper["time_per_step_s"]
    assert ec["cost_ratio_to_paper"] == pytest.approx(ratio, rel=1e-12)
    # the variants' target at 0.2 mm (100 steps): below 1e-6 rad over the whole sweep
    assert ec["max_error_theta_p_rad"] < 1e-6 < paper["max_error_theta_p_rad"]
    cells = _cells(html)
    for r in records:
        assert tables.fmt(r["max_error_theta_p_rad"], ".3e") in cells
        assert tables.fmt(r["wall_time_s"] * 1e3, ".3f") in cells
    # the fitted order of each variant: quoted, in the table column, and in the figure's legend
    for variant, rows in table.groupby("variant"):
        x, y = np.log(rows["step_m"].to_numpy()), rows["max_error_theta_p_rad"].to_numpy()
        keep = y > 1e-8
        order = np.polyfit(x[keep], np.log(y[keep]), 1)[0] if keep.sum() >= 2 else None
        text = "n/a" if order is None else f"{order:.2f}"
        assert facts[f"variants.{variant}.order"]["text"] == text
        assert tables.fmt(rows["fitted_order_theta_p"].iloc[0], ".2f") == text
    fig = variant_figures.plot_error_vs_step(records)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert f"paper (order {facts['variants.paper.order']['text']})" in labels
    figures.close(fig)


def test_diagnostics_table_equals_the_datasets(built):
    """ksm_<m>.parquet stores its diagnostics (finger.diagnostics), equal to diagnose() of
    its rows; the page's table quotes them; the paper's classes: a, b sequential, c coupled,
    d simultaneous, nothing ejected."""
    from core.datasets import parquet_diagnostics
    from core.diagnostics import diagnose

    cfg = load_config(built["config"])
    files = {e["file"]: e for e in read_manifest(built["out"])["files"]}
    cells = _cells(built["html"])
    classes = {}
    for name in "abcd":
        path = built["out"] / f"ksm_{name}.parquet"
        stored = parquet_diagnostics(path)
        p = cfg.mechanisms[name].design.as_vector()
        assert stored == diagnose(build.as_sweep(pd.read_parquet(path), p), p).as_dict()
        assert files[f"ksm_{name}.parquet"]["diagnostics"] == stored
        classes[name] = stored["closing_class"]
        assert not stored["ejected"] and not stored["workspace_exit"]
        assert tables.fmt(stored["theta_q_change_before_first_contact_rad"], ".3e") in cells
        assert tables.fmt(stored["grasp_actuator_force_N"], ".4f") in cells
        assert f"{tables.fmt(stored['min_margin_p_N'], '.3e')} at " \
               f"{tables.fmt(stored['min_margin_p_rho0_m'] * 1e3, '.3f')}" in cells
    assert classes == {"a": "sequential", "b": "sequential", "c": "coupled", "d": "simultaneous"}
    assert "<h2>Design map</h2>" not in built["html"]  # no map in this folder: no section


def test_design_map_section_appears_when_a_map_was_written(built, tmp_path):
    """A small map (3 x 2 designs, --serial) written into a copy of the folder first: the
    rebuilt report reuses the studies and adds the heatmaps with the map's computed facts."""
    import shutil

    from cli.main import main

    out = tmp_path / "out"
    shutil.copytree(built["out"], out, ignore=shutil.ignore_patterns("report"))
    result = CliRunner().invoke(main, ["-q", "design-map", str(built["config"]), "-m", "a",
                                       "--vary", "k_p=0:4 N*mm/rad:3", "--vary", "k_1=1:2 N*mm/rad:2",
                                       "--serial", "--no-figure", "-o", str(out)])
    assert result.exit_code == 0, result.output
    cfg = load_config(built["config"])
    assert "design_map" in build.page_figures(cfg, out)
    page = build.build_report(built["config"], out)
    html = page.read_text(encoding="utf-8")
    facts = json.loads((page.parent / "facts.json").read_text(encoding="utf-8"))
    assert "<h2>Design map</h2>" in html and (page.parent / "design_map.png").stat().st_size > 5000
    parts = pd.concat([pd.read_parquet(p) for p in sorted((out / "design_map").glob("part-*.parquet"))])
    assert facts["map.designs"]["text"] == "6" == facts["map.expected"]["text"]
    counts = parts["closing_class"].value_counts().to_dict()
    for c in ("sequential", "coupled", "simultaneous"):
        assert facts[f"map.class.{c}"]["value"] == counts.get(c, 0)
        assert facts[f"map.class.{c}"]["text"] in html
    assert counts.get("sequential", 0) > 0 and counts.get("simultaneous", 0) > 0  # k_p = 0 vs 4 N*mm/rad
    grasp = -(parts["grasp_f_np_N"] + parts["grasp_f_nq_N"])
    assert facts["map.grasp_max"]["text"] == f"{grasp.max():.3f} N"
    assert facts["map.first_min"]["text"] == f"{parts['first_contact_rho0_m'].min() * 1e3:.3f} mm"
    assert "<td>reused</td>" in html and "computed now" not in html  # the studies were not rerun


# --- figures -------------------------------------------------------------------
def test_fig5_areas_follow_the_models_contact_rule():
    """The shading of Fig. 5 equals the model's contact rule at configurations of the finger."""
    from core.model.design import paper_design

    p = paper_design("a").as_vector()
    lo, hi = qg2011.four_bar_workspace(p)
    th_p, th_1 = np.meshgrid(np.linspace(0.6, 1.2, 40), np.linspace(lo + 1e-3, hi - 1e-3, 40))
    th_q = np.vectorize(lambda t: qg2011.distal_angle(qg2011.four_bar(t, p)[0], p))(th_1)
    got = figures.contact_state_map(th_p, th_q, p)
    want = np.vectorize(lambda a, b: qg2011.contact_rule(a, b, p))(th_p, th_1)
    assert np.array_equal(got, want)
    assert set(np.unique(got)) == {0, 1, 2}


def test_figure_axes_state_units(built):
    from core.model.design import paper_design
    from core.model import api

    s = api.ksm_sweep(paper_design("a"), np.linspace(0.015, 0.035, 41))
    fig = figures.plot_fig4(s)
    labels = [a.get_xlabel() + a.get_ylabel() for a in fig.axes]
    assert "[mm]" in labels[0] and "[rad]" in labels[0] and "[mm]" in labels[1]
    figures.close(fig)
    fig = figures.plot_finger(s["theta_p"][0], s["theta_1"][0], s.design)
    assert "[mm]" in fig.axes[0].get_xlabel()
    figures.close(fig)


def test_envelope_keeps_extremes():
    x = np.linspace(0, 1, 100_001)
    y = np.abs(np.sin(40 * x)) + (x == x[54321]) * 5.0
    xs, ys = figures.envelope(x, y, 1000)
    assert xs.size <= 1000 and ys.max() == y.max() and ys.min() == y.min()


def test_figures_drawn_in_the_child_are_those_drawn_here(built, tmp_path):
    """Every figure, figures.pdf and grasp.gif (on two CPUs, the KSM figures, the GIF and
    every page drawn by a forked child, the KSM ones while the error study ran, the
    others' pages from the figures this process drew and sent it) are the bytes one
    process draws from the same datasets in page order."""
    from core.report.data import needed_files, read_data

    cfg = load_config(built["config"])
    data = read_data(cfg, built["out"], *needed_files(cfg))
    makers = build.figure_makers(data)
    with build.PagedFigures(tmp_path, makers) as paged:
        build.write_figures(makers, paged)
    build.write_grasp_gif(data.ksm, data.designs, data.figure_mechanism, data.distal_length, tmp_path)
    files = [build.PDF_NAME, "grasp.gif", *(f"{stem}.{ext}" for stem in makers for ext in ("png", "svg"))]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)
    for f in files:
        assert (tmp_path / f).read_bytes() == (built["page"].parent / f).read_bytes(), f


def test_figure_child_that_fails_is_an_error_and_leaves_nothing(tmp_path):
    from core.processes import fork_workers

    if fork_workers() < 2:
        pytest.skip("one CPU: the figures are drawn in the command's own process")
    cfg = load_config(small_config(tmp_path))
    child = build.FigureChild(cfg, tmp_path)
    child.start([f"missing_{m}.parquet" for m in cfg.mechanisms])  # the child cannot read them
    try:
        with pytest.raises(RuntimeError, match="drawing the figures failed in their process"):
            child.send_end()  # to a child alive or already ended: the same error
            child.collect(tmp_path)
    finally:
        child.close()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(STAGE_PREFIX)]


@pytest.mark.slow
def test_cli_report_on_the_papers_config(tmp_path):
    """The paper's config (QSM down to 0.2 um, 10^5 steps) through the real CLI."""
    from cli.main import main

    result = CliRunner().invoke(main, ["report", "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    facts = json.loads((tmp_path / "report" / "facts.json").read_text(encoding="utf-8"))
    assert facts["fig6.0.2um.steps"]["text"] == "100000"
    assert facts["fig4.first_contact_rho0"]["text"] == "21.637 mm"
    assert facts["fig4.second_contact_rho0"]["text"] == "25.663 mm"


# --- the page in a real browser ---------------------------------------------------
#: The report `make report` writes; checked too when it is there.
OUTPUTS_PAGE = Path(__file__).resolve().parents[1] / "outputs" / "report" / "index.html"


def look_at_in_a_browser(page: Path, chromium: str):
    """Load ``page`` in headless Chromium: every image decodes, the console stays
    clean, and a full-page screenshot 1280 px wide is saved next to the page."""
    from PIL import Image

    from tests.browser import WIDTH, load_page

    view = load_page(page, page.parent / "screenshot.png", chromium)
    assert [i["src"] for i in view.images] == re.findall(r'<img src="([^"]+)"', page.read_text(encoding="utf-8"))
    assert view.images and view.broken_images == [], view.broken_images
    assert view.errors == []
    with Image.open(view.screenshot) as shot:
        assert shot.size == (WIDTH, view.height)
        # a rendered page, not a blank one: the figures alone are taller than two windows
        assert view.height > 2 * 800 and len(shot.convert("L").getcolors(1 << 16)) > 16
    return view


@pytest.mark.browser
def test_report_reads_in_a_browser(built, chromium):
    view = look_at_in_a_browser(built["page"], chromium)
    stems = build.page_figures(load_config(built["config"]), built["out"])
    assert {f"{stem}.png" for stem in stems} | {"grasp.gif"} == {i["src"] for i in view.images}


@pytest.mark.browser
def test_generated_report_in_outputs_reads_in_a_browser(chromium):
    from tests.browser import REQUIRE_BROWSER

    if not OUTPUTS_PAGE.is_file():
        if os.environ.get(REQUIRE_BROWSER):
            pytest.fail(f"{REQUIRE_BROWSER} is set but {OUTPUTS_PAGE} is missing: `make report` writes it")
        pytest.skip("no outputs/report/index.html: `make report` writes it")
    look_at_in_a_browser(OUTPUTS_PAGE, chromium)
