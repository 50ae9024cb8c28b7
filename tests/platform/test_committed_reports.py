"""The committed study reports (``docs/results/REPORT/report.md``) are full runs of the
code they name: one per registered report, from its own command, on a clean tree, with
the studies named by their subject, never by an internal number."""
import re
from pathlib import Path

import pytest

from mjrescue.train import registry

ROOT = Path(__file__).resolve().parents[2]
registry.load_all()
NAMES = sorted(registry.REPORTS)


def _head(name: str) -> list[str]:
    path = ROOT / "docs" / "results" / name / "report.md"
    assert path.is_file(), f"{path} missing: run `mjrescue reproduce {name} --seed 0 --out {path.parent}`"
    return path.read_text().splitlines()[:12]


@pytest.mark.parametrize("name", NAMES)
def test_committed_report_header(name):
    head = _head(name)
    title = head[0]
    assert title.startswith("# ")
    assert not re.search(r"\bseed 0\d\d\b", title), f"{name}: title names a seed file: {title}"
    assert not re.search(r"\b(issue|session|notes?)\b", title, re.I), title
    text = "\n".join(head)
    assert f"- command: `mjrescue reproduce {name} --seed 0`" in text
    assert "QUICK" not in text, f"{name}: the committed report is a quick run"
    code = next(line for line in head if line.startswith("- code: git "))
    assert "uncommitted" not in code, f"{name}: made from a tree with uncommitted changes"


def test_every_committed_report_is_registered():
    folders = {p.parent.name for p in (ROOT / "docs" / "results").glob("*/report.md")
               if "- command: `mjrescue reproduce" in p.read_text()[:2000]}
    assert folders == set(NAMES)
