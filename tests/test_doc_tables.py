"""The docs' marked figures tables are what their benchmark results render to: a figure changes by running
the benchmark again (``python benchmarks/doc_tables.py``), never by hand."""

import json

from benchmarks import doc_tables


def test_every_marked_table_in_the_docs_matches_the_results_it_cites():
    stale = doc_tables.stale_tables()
    assert not stale, "tables that differ from their results (run python benchmarks/doc_tables.py):\n" + "\n".join(
        f"  {doc.name}: {kind} from {path}" for doc, kind, path, _ in stale)


def test_the_docs_mark_at_least_the_tables_this_check_was_built_for():
    text = (doc_tables.ROOT / "docs" / "identification.md").read_text()
    assert "<!-- table: identify-population benchmarks/results/identify-population.json -->" in text


def test_a_figure_edited_by_hand_is_found(tmp_path, monkeypatch):
    results = tmp_path / "benchmarks" / "results"
    results.mkdir(parents=True)
    (results / "r.json").write_text(json.dumps({"command": "python benchmarks/x.py", "units": 10, "columns": ["A"],
                                                "rows": [{"mismatch": "delay", "level": "0.1", "pass_at_zstar": "10/10",
                                                          "oracle_moves": "2.5", "cells": {"A": "8/10, 1.29x"}}]}))
    (tmp_path / "docs").mkdir()
    monkeypatch.setattr(doc_tables, "ROOT", tmp_path)
    body = doc_tables.render("robustness", "benchmarks/results/r.json", "test")
    (tmp_path / "README.md").write_text(f"<!-- table: robustness benchmarks/results/r.json -->\n{body}<!-- /table -->\n")
    assert doc_tables.stale_tables() == []
    (tmp_path / "README.md").write_text((tmp_path / "README.md").read_text().replace("8/10", "10/10"))
    assert [kind for _, kind, _, _ in doc_tables.stale_tables()] == ["robustness"]
