"""The measured figures of the README and the docs agree with bench/results
(bench/readme_tables.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _tables():
    spec = importlib.util.spec_from_file_location("readme_tables",
                                                  ROOT / "bench" / "readme_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pages_text() -> str:
    return "".join(p.read_text() for p in [ROOT / "README.md",
                                            *sorted((ROOT / "docs").glob("*.md"))])


def test_readme_tables_are_the_ones_the_benchmark_json_gives(capsys):
    rt = _tables()
    text = _pages_text()
    names = [m.group("name") for m in rt._BLOCK.finditer(text)]
    assert {"ingest", "build", "synthesize", "quality", "speech"} <= set(names), names
    assert rt.main(["--check"]) == 0, capsys.readouterr().err


def test_a_figure_edited_by_hand_is_caught_and_regenerated():
    rt = _tables()
    text = _pages_text()
    m = next(m for m in rt._BLOCK.finditer(text) if m.group("name") == "quality")
    body = m.group("body")
    digit = next(i for i, c in enumerate(body) if c.isdigit())
    forged = body[:digit] + str((int(body[digit]) + 1) % 10) + body[digit + 1:]
    tampered = text.replace(body, forged)
    assert tampered != text
    regenerated, problems = rt.render(tampered)
    assert not problems and regenerated == text


def test_an_unknown_table_or_missing_results_are_problems(tmp_path, monkeypatch):
    rt = _tables()
    monkeypatch.setattr(rt, "RESULTS", tmp_path)
    text = "a\n<!-- bench:nosuch -->\nx\n<!-- /bench:nosuch -->\n<!-- bench:build -->\n<!-- /bench:build -->\n"
    out, problems = rt.render(text)
    assert out == text
    assert any(p.startswith("nosuch: no such table") for p in problems)
    assert any(p.startswith("build:") and "missing" in p for p in problems)


def test_every_marker_on_the_pages_is_a_block_that_is_filled():
    """No ``bench:`` marker escapes the block pattern (a name with a digit once did, and
    its table stayed empty while the check passed), and no block is left empty."""
    import re

    rt = _tables()
    text = _pages_text()
    opened = re.findall(r"<!-- bench:(\S+) -->", text)
    blocks = list(rt._BLOCK.finditer(text))
    assert sorted(m.group("name") for m in blocks) == sorted(opened)
    empty = [m.group("name") for m in blocks if not m.group("body").strip()]
    assert not empty, empty


def test_results_as_the_bench_harness_stamps_them_still_give_every_table(tmp_path, monkeypatch):
    """bench/common.py's Bench adds the run's provenance: at the top and per part of the
    files keyed by part, inside each entry of those keyed by run (quality, warm,
    icechunk); every table still renders from such files, its figures unchanged."""
    import json
    import re
    import sys

    rt = _tables()
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from common import provenance
    finally:
        sys.path.remove(str(ROOT / "bench"))
    prov = provenance()
    assert set(prov) == {"commit", "date", "machine"}
    keyed_by_run = {"quality", "quality_heldout", "warm", "icechunk"}
    for src in (ROOT / "bench" / "results").glob("*.json"):
        d = json.loads(src.read_text())
        if src.stem in keyed_by_run:
            for entry in d.values():
                entry.update(prov)
                entry.setdefault("provenance", {})["loo"] = prov
        else:
            d.update(prov)
            d.setdefault("provenance", {})["some_part"] = prov
        (tmp_path / src.name).write_text(json.dumps(d))
    text = _pages_text()
    before, problems = rt.render(text)
    assert not problems
    monkeypatch.setattr(rt, "RESULTS", tmp_path)
    after, problems = rt.render(text)
    assert not problems

    def figures(t):  # the tables without their source lines (hash, commit, date)
        return re.sub(r"\n\*Source: .*\*\n", "\n", t)

    assert figures(after) == figures(before)


def test_the_source_line_names_every_run_recorded_in_the_json_nested_ones_too():
    rt = _tables()
    doc = {"rig": {"commit": "abc1234 a subject", "date": "2026-12-22 09:17:15",
                   "machine": "x86_64, 2 cores", "provenance": {"loo": {"commit": "abc1234 a subject",
                   "date": "2026-12-22 09:17:15", "machine": "x86_64, 2 cores"}}},
           "rig2": {"commit": "def5678 another", "date": "2026-12-22 09:18:40"},
           "baseline": [{"when": "2026-12-15T08:19:21+0000"}]}
    assert rt._records(doc) == ["abc1234, 2026-12-22 09:17:15, x86_64, 2 cores",
                                "def5678, 2026-12-22 09:18:40", "2026-12-15T08:19:21+0000"]
    assert rt._records({"figures": {"a": 1.0}}) == []
    assert rt._records({"figures": {"a": 1.0}, "_committed_in": {
        "commit": "88f7e69", "date": "2026-12-17 16:44:48", "note": "from git log"}}) == [
        "committed in 88f7e69, 2026-12-17 16:44:48 (from git log)"]
    text = (ROOT / "README.md").read_text()
    assert "quality_heldout.json` (sha256" in text and "runs recorded in it:" in text
