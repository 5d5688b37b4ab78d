"""``finger report CONFIG`` on a linkage config (core/report/linkage_report.py): it builds
through the CLI, every image the page names exists and every image file is named,
the events it quotes are those of the KSM datasets beside it, the GIFs animate,
figures.pdf holds every figure, a second build reuses the studies, and the page
reads in a browser."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from core.linkage_config import load_linkage_config
from core.output import read_manifest
from core.report import linkage_report
from tests.validation_run import check_section, validate_into

THREE = Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml"


def small_config(folder: Path) -> Path:
    """configs/three-phalanx.yaml with a coarser sweep and its coarsest QSM step only."""
    data = yaml.safe_load(THREE.read_text(encoding="utf-8"))
    data["sweep"]["points"] = 31
    data["qsm"]["steps"] = ["1 deg"]
    path = folder / "three.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def report(config: Path, out: Path):
    result = CliRunner().invoke(main, ["-q", "-o", str(out), "report", str(config)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return out / "report" / "index.html"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("linkage_report")
    config = small_config(root)
    out = root / "out"
    validated = validate_into(config, out)  # MuJoCo's comparison: the page's section
    page = report(config, out)
    return {"config": config, "out": out, "page": page, "html": page.read_text(encoding="utf-8"),
            "validated": validated,
            "facts": json.loads((page.parent / "facts.json").read_text(encoding="utf-8"))}


def images_of(html: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', html)


@pytest.mark.image
def test_the_page_shows_every_image_written_and_only_those(built):
    folder = built["page"].parent
    src = images_of(built["html"])
    on_disk = sorted(p.name for p in folder.iterdir() if p.suffix in (".png", ".gif"))
    assert sorted(src) == on_disk
    cfg = load_linkage_config(built["config"])
    stems = linkage_report.page_figures(cfg, built["out"])
    assert {f"{s}.png" for s in stems} | {f"grasp_{m}.gif" for m in cfg.mechanisms} == set(src)
    for stem in stems:  # each figure also as SVG, linked from its caption
        assert (folder / f"{stem}.svg").read_bytes().startswith(b"<?xml") and f'href="{stem}.svg"' in built["html"]
    assert not [p for p in built["out"].iterdir() if ".tmp-" in p.name or ".old-" in p.name]


@pytest.mark.image
def test_gifs_animate_and_the_pdf_has_a_page_per_figure(built):
    from PIL import Image

    folder = built["page"].parent
    cfg = load_linkage_config(built["config"])
    for m in cfg.mechanisms:
        with Image.open(folder / f"grasp_{m}.gif") as gif:
            assert gif.n_frames > 1
    pdf = (folder / "figures.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page\b", pdf)) == len(linkage_report.page_figures(cfg, built["out"]))


def test_the_mujoco_section_quotes_the_validate_files(built):
    if not built["validated"]:
        pytest.skip("mujoco not installed: pip install finger[mujoco]")
    cfg = load_linkage_config(built["config"])
    check_section(built["out"], cfg.mechanisms, built["html"], built["facts"])
    assert "validation" in linkage_report.page_figures(cfg, built["out"])


def test_facts_hold_the_events_of_the_ksm_datasets(built):
    cfg = load_linkage_config(built["config"])
    facts = built["facts"]
    for m in cfg.mechanisms:
        df = pd.read_parquet(built["out"] / f"ksm_{m}.parquet")
        event = df["is_event"].to_numpy()
        state = df["contact_state"].to_numpy()
        expected = []  # (command, contact, kind) of every contact each event row changes
        for i in np.flatnonzero(event):
            changed = int(state[i]) ^ int(state[i - 1])
            for k, c in enumerate(cfg.mechanisms[m].names.contacts):
                if changed >> k & 1:
                    expected.append((df[cfg.command].iloc[i], c, "established" if state[i] >> k & 1 else "released"))
        assert expected, m
        assert facts[f"{m}.events.count"]["value"] == len(expected)
        for k, (u, c, kind) in enumerate(expected):
            fact = facts[f"{m}.event.{k}.command"]
            assert fact["value"] == u and fact["source"] == f"ksm_{m}.parquet: {c} {kind}"
            assert fact["text"] in built["html"]
    # the frictionless mechanism ejects its middle phalanx: the page says so
    assert facts["frictionless.grasp_f_n.c_2"]["value"] == 0.0
    assert "Released by a tensile normal force (ejected): c_2" in built["html"]


def test_the_qsm_error_table_is_the_error_study(built):
    summary = pd.read_parquet(built["out"] / "error_stick.parquet")
    facts = built["facts"]
    for b in ("phalanx_1", "phalanx_2", "phalanx_3"):
        fact = facts[f"qsm.1deg.max_err.{b}"]
        assert fact["value"] == summary[f"max_abs_err_phalanx_{b}"].iloc[0] > 0
        assert fact["text"] in built["html"]
    assert facts["qsm.1deg.points"]["value"] == 111


def test_drawing_rows_rebuilt_from_the_dataset_are_the_ksm_rows(built):
    """The drawings reuse the datasets: the rows rebuilt from ksm_<m>.parquet are the
    model's rows where a drawing reads them (command, state, events, q, stick points)."""
    from core.linkage_study import run_ksm
    from core.model.linkage import ksm, layout

    cfg = load_linkage_config(built["config"])
    cl = cfg.mechanisms["stick"]
    run = run_ksm(cfg, "stick")
    rows = linkage_report.rows_from_table(cfg, cl, linkage_report.read_columns(built["out"] / "ksm_stick.parquet"))
    a, b = layout.split_rows(cl.linkage, run.rows), layout.split_rows(cl.linkage, rows)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.state, b.state) and np.array_equal(a.event, b.event)
    assert np.array_equal(a.q, b.q)
    on = np.array([[(s >> c) & 1 for c in range(len(cl.names.contacts))] for s in a.state], bool)
    assert on.any()
    np.testing.assert_allclose(b.contact_pt[on], a.contact_pt[on], atol=1e-12)
    assert rows.shape[1] == ksm.row_width(cl.linkage)


def test_a_second_report_reuses_the_studies(built):
    out = built["out"]
    manifest = (out / "manifest.json").read_bytes()
    def studies():  # the study files (not finger validate's, which the report only reads)
        return {p.name: p.stat().st_mtime_ns for p in out.glob("*.parquet") if not p.name.startswith("validate_")}

    stamps = studies()
    cfg = load_linkage_config(built["config"])
    assert linkage_report.planned_steps(cfg, out) == len(linkage_report.report_stages(cfg, out))
    report(built["config"], out)
    assert (out / "manifest.json").read_bytes() == manifest
    assert studies() == stamps
    facts = json.loads((out / "report" / "facts.json").read_text(encoding="utf-8"))
    assert facts["data.computed"]["value"] == 0 and facts["data.reused"]["value"] == len(stamps)
    assert built["facts"]["data.reused"]["value"] == 0  # the first build computed them all
    assert {e["file"] for e in read_manifest(out)["files"]} >= set(stamps)


@pytest.mark.browser
def test_linkage_report_reads_in_a_browser(built, chromium):
    from tests.test_report import look_at_in_a_browser

    view = look_at_in_a_browser(built["page"], chromium)
    assert {i["src"] for i in view.images} == set(images_of(built["html"]))
