"""What every study report is made of: the run folder, provenance, cached trials,
tables with the paper beside ours, figures, CSVs and ``report.md``.

A report is a function registered with :func:`study_report`, which opens its
:class:`ReportRun` on the report's folder and hands it over; the report runs its
trials through :meth:`ReportRun.trials` (cached in ``DIR/.trials``, so an
interrupted report redoes only what did not finish),
writes its tables with :func:`write_csv` and its figures with
:meth:`ReportRun.figure`, and assembles ``report.md`` from computed values only
(:meth:`ReportRun.write_report`), headed by the run's provenance: command, budget,
seeds, wall time, machine, load, git commit and whether the tree was dirty.

Numbers in a report's prose come from the run: a sentence is a format string
filled from results (:func:`fmt`), never a typed figure.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..registry import register_report
from ..runio import atomic_write_text, git_commit, machine_description, save_figure
from ..sweep import Trial, cache_path, load_cached, run_trials

__all__ = ["ReportRun", "study_report", "Trial", "fmt", "fmt_p", "md_table", "write_csv",
           "csv_text", "sha1_of", "pyplot", "save_plot", "load_average", "git_dirty",
           "save_figure", "template_slips"]


# ------------------------------------------------------------------ prose
#: What a sentence filled from results shows when a slot came out empty: an undefined
#: number with its unit after it ("a median gain of n/a s"), a list that was empty
#: ("does with none."), Python's None or NaN, an unfilled format field, empty brackets,
#: a space before punctuation or two in a row (an empty string between two words).
SLIP_PATTERNS = {
    "an undefined number with a unit": r"\b(?:n/a|nan|NaN|inf)\s+(?:s|ms|us|m|%|episodes?|moves?|steps?)\b",
    "an empty list": r"\b(?:with|of|in|for|by|are|is|and) none\b[.;,)]",
    "Python's None or NaN": r"(?<![`\w])(?:None|nan|NaN)(?![`\w])",
    "an unfilled format field": r"\{[A-Za-z_][A-Za-z0-9_.]*(?:![rsa])?(?::[^{}]*)?\}",
    "empty brackets": r"\(\s*\)|\[\s*\]",
    "a space before punctuation": r"\w \s*[,.;:](?=\s|$)",
    "two spaces in a sentence": r"\S {2,}\S",
    "a doubled word": r"\b(the|a|of|and|in|to|is|with)\s+\1\b",
}


def template_slips(text: str) -> list[str]:
    """The slips of :data:`SLIP_PATTERNS` in a report's prose, as ``"line N: what:
    excerpt"``: the lines outside tables (``|``), code fences and inline code, headings
    and image links, where sentences are built from format strings. Tables may show
    ``n/a`` for an undefined cell; prose names the case instead."""
    import re

    out, fence = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        s = line.strip()
        if fence or not s or s.startswith(("|", "#", "![", "<")):
            continue
        s = re.sub(r"`[^`]*`", "`code`", s)  # names in code are not prose
        s = re.sub(r"!?\[[^\]]*\]\([^)]*\)", "[link]", s)  # nor images and links
        for what, pat in SLIP_PATTERNS.items():
            m = re.search(pat, s)
            if m:
                out.append(f"line {n}: {what}: ...{s[max(0, m.start() - 30):m.end() + 30]}...")
    return out


# ------------------------------------------------------------------ numbers
def fmt(v: Any, nd: int = 3, pct: bool = False, na: str = "n/a") -> str:
    """One number for a table or a sentence.

    Booleans as ``True``/``False``, integers as they are, floats with ``nd`` decimals
    (``pct``: as a percentage with one decimal), magnitudes >= 1e5 in 4 significant
    digits, NaN/None as ``na``; anything else as ``str``.
    """
    if v is None:
        return na
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return f"{100 * int(v):.1f} %" if pct else str(int(v))
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(float(v)):
            return na
        if pct:
            return f"{100 * float(v):.1f} %"
        if abs(v) >= 1e5:
            return f"{v:.4g}"
        return f"{v:.{nd}f}"
    return str(v)


def fmt_p(p: Any, digits: int = 3, na: str = "n/a") -> str:
    """A p-value in ``digits`` significant digits (``0.5``, ``0.00104``, ``3.43e-06``), so a
    small one keeps its size where :func:`fmt`'s fixed decimals would print ``0.000``;
    NaN/None as ``na``."""
    if p is None or not math.isfinite(float(p)):
        return na
    return f"{float(p):.{digits}g}"


def md_table(header: Sequence[str], rows: Iterable[Sequence[Any]],
             cell: Callable[[Any], str] = fmt) -> str:
    """A markdown table; every cell through ``cell`` (default :func:`fmt`)."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(cell(v) for v in r) + " |")
    return "\n".join(out)


def csv_text(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
             float_format: str | None = None, na_rep: str | None = None,
             lineterminator: str = "\n") -> str:
    """``rows`` as CSV text with ``columns`` (missing keys and None empty).

    Floats (numpy's too) are written with ``float_format`` (``"%.6g"``) where given,
    else as Python's shortest repr; NaN as ``na_rep`` where given (else as the float
    format writes it). Integers and booleans as they are. Lines end in
    ``lineterminator`` (``"\r\n"`` is what :class:`csv.DictWriter` writes by default).
    """

    def cell(v):
        if v is None:
            return ""
        if isinstance(v, (bool, np.bool_)):
            return str(bool(v))
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            v = float(v)
            if na_rep is not None and math.isnan(v):
                return na_rep
            return float_format % v if float_format else repr(v)
        return v

    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator=lineterminator)
    w.writerow(list(columns))
    for r in rows:
        w.writerow([cell(r.get(c)) for c in columns])
    return buf.getvalue()


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
              float_format: str | None = None, na_rep: str | None = None) -> Path:
    """``rows`` as CSV with ``columns`` (:func:`csv_text`, lines ending in ``\n``),
    atomically."""
    return atomic_write_text(path, csv_text(rows, columns, float_format, na_rep))


def sha1_of(path: str | Path) -> str | None:
    """SHA-1 of a file's bytes (None when it cannot be read)."""
    try:
        return hashlib.sha1(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def pyplot():
    """matplotlib's pyplot on the Agg backend (no screen needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_plot(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save ``fig`` as ``path`` (its folder made; atomically, :func:`save_figure`) and
    close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=dpi)
    pyplot().close(fig)
    return path


# --------------------------------------------------------------- provenance
def load_average() -> str:
    """The 1, 5 and 15 minute load averages, or ``n/a``."""
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def git_dirty(exclude: str | Path | None = None) -> bool | None:
    """Whether the package's git tree has uncommitted changes (None: not a checkout).
    ``exclude``: a folder left out of the check (a report's own output folder, whose
    committed files the report is rewriting)."""
    try:
        here = Path(__file__).resolve().parent
        cmd = ["git", "status", "--porcelain", "--untracked-files=no"]
        if exclude is not None:
            cmd += ["--", ":/", f":(exclude){Path(exclude).resolve()}"]
        out = subprocess.run(cmd, cwd=here, capture_output=True, text=True, timeout=5)
        return bool(out.stdout.strip()) if out.returncode == 0 else None
    except Exception:
        return None


# --------------------------------------------------------------------- run
class ReportRun:
    """One run of a report into its folder ``out``.

    ``command`` is what reproduces it (default: ``mjrescue reproduce NAME
    [--quick] --seed S``); the wall time counts from construction.
    """

    def __init__(self, name: str, out_dir: str | Path, *, quick: bool = False, seed: int = 0,
                 backend: str = "local", address: str | None = None,
                 command: str | None = None):
        self.name = name
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.quick = bool(quick)
        self.seed = int(seed)
        self.backend = backend
        self.address = address
        self.command = command or (f"mjrescue reproduce {name}{' --quick' if quick else ''} "
                                   f"--seed {seed}")
        self.t0 = time.time()
        self.cache_dir = self.out / ".trials"

    # ------------------------------------------------------------ trials
    def trials(self, fn: Callable[[dict, int], dict], trials: Sequence[Trial], *,
               workers: int | None = None, desc: str = "trials", progress: bool = True,
               local: bool = False, cached: bool = True) -> list[dict]:
        """Run ``trials`` of ``fn`` (cached in ``DIR/.trials``) on the report's backend;
        ``local``: in this process whatever the backend; ``cached=False``: no trial
        cache (trials that keep their own results, e.g. a training run's folder)."""
        cache_dir = self.cache_dir if cached else None
        if local:
            return run_trials(fn, trials, workers=0, cache_dir=cache_dir, desc=desc,
                              progress=progress)
        return run_trials(fn, trials, backend=self.backend, address=self.address,
                          workers=workers, cache_dir=cache_dir, desc=desc,
                          progress=progress)

    def forget_stale(self, fn: Callable, trials: Sequence[Trial], path_key: str,
                     sha_key: str = "model_sha1") -> None:
        """Drop cached results of ``trials`` whose artefact changed or went away.

        A cached trial that produced a file (e.g. a model) counts only while that file
        is still there with the SHA-1 it recorded: ``hit[path_key]`` is the file's path
        (or a key of the trial's parameters naming it), ``hit[sha_key]`` its SHA-1.
        """
        for t in trials:
            path = cache_path(self.cache_dir, fn, t)
            hit = load_cached(path)
            if hit is None or sha_key not in hit:
                continue
            artefact = hit.get(path_key) or t.params.get(path_key)
            if artefact is None or sha1_of(artefact) != hit[sha_key]:
                path.unlink(missing_ok=True)

    # ------------------------------------------------------------ output
    def path(self, name: str) -> Path:
        p = self.out / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def figure(self, fig, name: str, dpi: int = 110) -> str:
        """Save ``fig`` as ``DIR/name`` (closed afterwards); returns ``name``."""
        save_plot(fig, self.path(name), dpi=dpi)
        return name

    def write_csv(self, name: str, rows, columns, **kw) -> Path:
        return write_csv(self.path(name), rows, columns, **kw)

    def wall(self) -> float:
        return time.time() - self.t0

    def provenance(self) -> dict[str, Any]:
        """Command, git commit and dirtiness, machine, load and wall time so far."""
        return {"command": self.command, "git_commit": git_commit(), "git_dirty": git_dirty(exclude=self.out),
                "machine": machine_description(), "load_average": load_average(),
                "wall_time_s": round(self.wall(), 1), "python": sys.version.split()[0]}

    def header(self, title: str, *, budget: str, seeds: str,
               extra: Sequence[str] = ()) -> str:
        """The report's title and its provenance, as markdown."""
        p = self.provenance()
        commit = p["git_commit"] or "unknown"
        dirty = {True: " (with uncommitted changes)", False: "", None: ""}[p["git_dirty"]]
        lines = [f"# {title}", "",
                 f"- command: `{p['command']}`",
                 f"- budget: {budget}",
                 f"- seeds: {seeds}",
                 f"- wall time: {p['wall_time_s']:.1f} s (whole report, including figures)",
                 f"- machine: {p['machine']}; load average at the end {p['load_average']}",
                 f"- code: git {commit}{dirty}",
                 *[f"- {e}" for e in extra], ""]
        return "\n".join(lines)

    def write_report(self, parts: Sequence[str]) -> Path:
        """``DIR/report.md`` from its parts (strings, joined by blank lines)."""
        text = "\n\n".join(p.strip("\n") for p in parts if p) + "\n"
        return atomic_write_text(self.out / "report.md", text)


def study_report(name: str, description: str):
    """Register a report: ``@study_report("evacuation-table-2", "...")`` on a function
    ``fn(out_dir, quick=..., backend=..., seed=..., address=..., run=ReportRun, ...)``.

    The registered entry (what ``mjrescue reproduce NAME`` calls) opens the report's
    :class:`ReportRun` on ``out_dir`` with the command's options and hands it to ``fn``
    as ``run``, so no report builds its run folder or provenance itself."""
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def entry(out_dir, quick: bool = False, backend: str = "local", seed: int = 0,
                  address: str | None = None, **kwargs):
            run = ReportRun(name, out_dir, quick=quick, seed=seed, backend=backend,
                            address=address)
            return fn(out_dir, quick=quick, backend=backend, seed=seed, address=address,
                      run=run, **kwargs)

        register_report(name, description)(entry)
        return entry

    return deco
