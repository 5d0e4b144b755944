"""``paper_tables.py report`` rewrites docs/results.md and keeps its hand-written part."""

from __future__ import annotations

from pathlib import Path

from script_loader import load_script


def test_report_keeps_the_hand_written_part(tmp_path: Path) -> None:
    report = load_script("paper_tables_report")
    results = tmp_path / "docs" / "results"
    results.mkdir(parents=True)
    written = report.write_report(results, {})
    assert report.KEEP_BEGIN not in written.read_text()
    hand = f"{report.KEEP_BEGIN}\n## What the tables say\n\nProse.\n{report.KEEP_END}"
    written.write_text(f"# old title\n\n{hand}\n\n## Main table\n\nold rows\n")
    text = report.write_report(results, {}).read_text()
    assert text.startswith("# The paper's evidence") and text.count(hand) == 1
    assert "old rows" not in text and "No row of this table has been run yet." in text
    assert text.index(hand) < text.index("## Main table")
