"""The project stands on its own: every reading it cites is in docs/reading.md,
and no file points outside the repository for the paper or the readings."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
READING = ROOT / "docs" / "reading.md"
#: The project's own text files: code, configs, docs, tests, CI.
SUFFIXES = (".py", ".md", ".yaml", ".toml")
#: How a reading is cited: "reading R4", "readings R4 and R5", "(R4)", "docs/reading.md#r4".
CITATION = re.compile(r"\breadings? (R\d+)(?: and (R\d+))?|\((R\d+)[,)]|reading\.md#r(\d+)")


def project_files():
    skip = {".venv", "outputs", ".git", ".pytest_cache", "build", "dist"}
    for path in ROOT.rglob("*"):
        if path.is_file() and not skip & set(path.relative_to(ROOT).parts) and (
                path.suffix in SUFFIXES or path.name in ("Makefile", "run")):
            yield path


def test_reading_ids_are_r1_to_r12_in_order_with_the_ground_truth_and_the_figures():
    text = READING.read_text(encoding="utf-8")
    assert re.findall(r"^### (R\d+)$", text, re.M) == [f"R{i}" for i in range(1, 13)]
    assert "## Ground truth for every derivative" in text and "## What the paper reports" in text
    assert "doi.org/10.5194/ms-2-73-2011" in text


def test_every_cited_reading_exists():
    ids = set(re.findall(r"^### (R\d+)$", READING.read_text(encoding="utf-8"), re.M))
    cited = {}
    for path in project_files():
        for match in CITATION.finditer(path.read_text(encoding="utf-8", errors="replace")):
            for rid in filter(None, match.groups()):
                rid = rid if rid.startswith("R") else f"R{rid}"
                cited.setdefault(rid, path.relative_to(ROOT))
    assert len(cited) >= 10  # the code, configs and docs do cite them
    assert {rid: str(where) for rid, where in cited.items() if rid not in ids} == {}


def test_no_file_points_outside_the_project_for_the_paper_or_its_reading():
    outside = re.compile("shared" + "/|reading-the-paper|notes reading|quennouelle-gosselin-2011\\.md")
    here = Path(__file__).resolve()  # the one file that names them, in the pattern above
    hits = [f"{path.relative_to(ROOT)}:{n}" for path in project_files() if path != here
            for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
            if outside.search(line)]
    assert hits == []
