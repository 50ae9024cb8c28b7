"""A report's sentences are format strings filled from results: none of the committed
reports shows a slot that came out empty ("a median gain of n/a s", "every point does
with none.", None, an unfilled field, a space before punctuation).
``tests/evacuation/test_evacuation_reports.py`` holds the quick runs to the same check."""

from __future__ import annotations

from pathlib import Path

import pytest

from mjrescue.train.reports.toolkit import template_slips

ROOT = Path(__file__).resolve().parents[2]
REPORTS = sorted((ROOT / "docs" / "results").glob("*/report.md"))


@pytest.mark.parametrize("path", REPORTS, ids=[p.parent.name for p in REPORTS])
def test_committed_report_prose_has_no_empty_slot(path):
    slips = template_slips(path.read_text())
    assert not slips, "\n".join(slips)


def test_the_slip_finder_sees_each_kind_and_leaves_tables_and_code_alone():
    text = "\n".join([
        "The 0 points have a median gain of n/a s in the complex room.",
        "No point meets the target with alpha 0.1; every point does with none.",
        "The pick is {pick} with score None.",
        "collab median 20 , independent 21 (p = nan)",
        "the  gap and and the rest ()",
        "| alpha | n/a | None |",
        "```", "x = {a}", "```",
        "Its name is `None`, see ![](figures/x.png).",
    ])
    kinds = [s.split(": ")[1] for s in template_slips(text)]
    assert kinds == ["an undefined number with a unit", "an empty list",
                     "Python's None or NaN", "an unfilled format field",
                     "Python's None or NaN", "a space before punctuation",
                     "empty brackets", "two spaces in a sentence", "a doubled word"]
