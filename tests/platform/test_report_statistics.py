"""The statistics the reports print (:mod:`mjrescue.train.reports.stats`), each pinned to
a value computed by hand or by another route, on data chosen so that the plausible
wrong readings (another ANOVA type, Levene's median centre, a one-sided Wilcoxon, Holm's
values on other rows, a bootstrap of one arm) give another answer."""

from __future__ import annotations

import ast
from itertools import combinations
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from mjrescue.train.reports import stats as st

REPORTS = Path(st.__file__).resolve().parent


# ------------------------------------------------------------------ ANOVA Type III
def _unbalanced():
    """A 2 x 2 design with 2, 3, 4 and 5 observations per cell and an interaction."""
    cells = {("simple", "collab"): [10.0, 12.0],
             ("simple", "independent"): [13.0, 15.0, 14.5],
             ("complex", "collab"): [20.0, 23.0, 19.0, 22.0],
             ("complex", "independent"): [31.0, 28.0, 35.0, 30.0, 29.5]}
    return pd.DataFrame([dict(environment=e, condition=c, y=v)
                         for (e, c), vs in cells.items() for v in vs])


def _design(df, drop: str | None = None):
    """Columns of the sum-to-zero coded two-way model (intercept, a, b, a:b), less
    ``drop``: written out with numpy, not through a formula."""
    a = np.where(df.environment == "complex", 1.0, -1.0)
    b = np.where(df.condition == "independent", 1.0, -1.0)
    cols = {"Intercept": np.ones(len(df)), "environment": a, "condition": b,
            "environment:condition": a * b}
    return np.column_stack([v for k, v in cols.items() if k != drop]), cols


def _sse(X, y):
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ beta
    return float(e @ e), beta, e


def test_anova_is_type_iii_on_unbalanced_cells():
    """Type III: each effect's SS is the rise of the residual SS when its (sum-coded)
    column leaves the full model; F = (SS / 1) / (SSE / (n - 4)). The Type I and II
    sums differ on these cells, so the pin tells the types apart."""
    import statsmodels.api as sm
    from statsmodels.formula.api import ols

    df = _unbalanced()
    y = df.y.to_numpy()
    X, _ = _design(df)
    sse, _, _ = _sse(X, y)
    dfr = len(y) - 4
    tab = st.two_way_anova(df, "y")
    assert list(tab.index) == ["environment", "condition", "environment:condition", "Residual"]
    assert tab.loc["Residual", "sum_sq"] == pytest.approx(sse)
    assert tab.loc["Residual", "df"] == dfr
    assert tab.loc["Residual", "mean_sq"] == pytest.approx(sse / dfr, rel=1e-12)
    for src in ("environment", "condition", "environment:condition"):
        ss = _sse(_design(df, drop=src)[0], y)[0] - sse
        f = ss / (sse / dfr)
        assert tab.loc[src, "sum_sq"] == pytest.approx(ss, rel=1e-9)
        assert tab.loc[src, "df"] == 1
        assert tab.loc[src, "mean_sq"] == pytest.approx(ss, rel=1e-9)
        assert tab.loc[src, "F"] == pytest.approx(f, rel=1e-9)
        assert tab.loc[src, "p"] == pytest.approx(sps.f.sf(f, 1, dfr), rel=1e-9)
    model = ols("y ~ C(environment) * C(condition)", data=df).fit()
    for typ in (1, 2):
        other = sm.stats.anova_lm(model, typ=typ)
        assert abs(other.iloc[0]["sum_sq"] - tab.loc["environment", "sum_sq"]) > 1.0, typ
    # the intercept's row, and treatment coding under typ=3, give other sums too
    treat = sm.stats.anova_lm(model, typ=3)
    assert abs(treat.loc["C(environment)", "sum_sq"] - tab.loc["environment", "sum_sq"]) > 1.0


def test_anova_robust_is_the_hc3_wald_test():
    """``robust="hc3"``: F of each one-column effect is ``beta_k^2 / V_kk`` with MacKinnon
    and White's HC3 covariance ``(X'X)^-1 X' diag(e_i^2 / (1 - h_i)^2) X (X'X)^-1``."""
    df = _unbalanced()
    y = df.y.to_numpy()
    X, cols = _design(df)
    _, beta, e = _sse(X, y)
    xtx_inv = np.linalg.inv(X.T @ X)
    h = np.einsum("ij,jk,ik->i", X, xtx_inv, X)
    meat = X.T @ (X * (e ** 2 / (1 - h) ** 2)[:, None])
    V = xtx_inv @ meat @ xtx_inv
    tab = st.two_way_anova(df, "y", robust="hc3")
    plain = st.two_way_anova(df, "y")
    for k, src in enumerate(cols):
        if src == "Intercept":
            continue
        f = beta[k] ** 2 / V[k, k]
        assert tab.loc[src, "F"] == pytest.approx(f, rel=1e-8)
        assert abs(tab.loc[src, "F"] - plain.loc[src, "F"]) > 1e-3


# ------------------------------------------------------------------ Levene
def test_levene_is_centred_on_the_cell_means_of_skewed_cells():
    """W = (N - k) / (k - 1) * sum n_i (Z_i. - Z..)^2 / sum (Z_ij - Z_i.)^2 with
    Z_ij = |y_ij - mean_i| (Levene 1960); on skewed cells the median centre
    (Brown-Forsythe, scipy's default) gives another W."""
    cells = {("simple", "collab"): [1.0, 2.0, 3.0, 14.0],
             ("simple", "independent"): [5.0, 5.5, 6.0, 30.0, 7.0],
             ("complex", "collab"): [2.0, 2.5, 9.0],
             ("complex", "independent"): [10.0, 11.0, 12.0, 13.0, 40.0, 11.5]}
    df = pd.DataFrame([dict(environment=e, condition=c, y=v)
                       for (e, c), vs in cells.items() for v in vs])
    z = [np.abs(np.array(v) - np.mean(v)) for v in cells.values()]
    n_all = sum(len(g) for g in z)
    zbar = np.concatenate(z).mean()
    between = sum(len(g) * (g.mean() - zbar) ** 2 for g in z)
    within = sum(((g - g.mean()) ** 2).sum() for g in z)
    w = (n_all - 4) / 3 * between / within
    got_w, got_p = st.levene_test(df, "y")
    assert got_w == pytest.approx(w, rel=1e-12)
    assert got_p == pytest.approx(sps.f.sf(w, 3, n_all - 4), rel=1e-10)
    median_w = sps.levene(*map(np.array, cells.values()), center="median").statistic
    assert abs(median_w - w) > 0.05


# ------------------------------------------------------------------ Wilcoxon
def _exact_two_sided(d) -> float:
    """Exact two-sided signed-rank p by enumerating every sign pattern (no ties)."""
    d = np.asarray(d, float)
    d = d[d != 0]
    ranks = sps.rankdata(np.abs(d))
    w_plus = ranks[d > 0].sum()
    n = len(d)
    sums = [sum(c) for k in range(n + 1) for c in combinations(ranks, k)]
    total = len(sums)
    lo = sum(s <= w_plus for s in sums) / total
    hi = sum(s >= w_plus for s in sums) / total
    return min(1.0, 2 * min(lo, hi))


@pytest.mark.parametrize("d, p", [
    ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2 / 64),          # every difference positive
    ([-1.0, -2.0, -3.0, -4.0, -5.0, -6.0], 2 / 64),    # the same, negative
    ([1.0, -2.0, 3.0, 4.0, 5.0, 6.0], 6 / 64),         # W- = 2: {}, {1}, {2} of 64
    ([-1.0, 2.0, -3.0, -4.0, -5.0, -6.0], 6 / 64),
    ([0.0, 0.0, 1.5, 2.5, -3.5, 4.5, 5.5, 6.5], None),  # zeros dropped (Wilcoxon's own)
])
def test_wilcoxon_is_two_sided_both_ways(d, p):
    """Two-sided, whichever arm is smaller: a one-sided test gives p/2 one way and
    about 1 the other."""
    expect = _exact_two_sided(d) if p is None else p
    assert _exact_two_sided(d) == pytest.approx(expect)
    assert st.wilcoxon_p(d) == pytest.approx(expect, rel=1e-12)
    y = np.linspace(10.0, 20.0, len(d))
    assert st.wilcoxon_p(y + np.asarray(d), y) == pytest.approx(expect, rel=1e-9)
    assert st.wilcoxon_p(y, y + np.asarray(d)) == pytest.approx(expect, rel=1e-9)


def test_wilcoxon_without_differences_is_one():
    assert st.wilcoxon_p([3.0, 4.0], [3.0, 4.0]) == 1.0
    assert st.wilcoxon_p(np.zeros(5)) == 1.0
    # every difference the same non-zero value is a difference, tested as scipy tests it
    for v in (-1.0, 1.0, 2.5):
        p = st.wilcoxon_p(np.full(6, v))
        assert p == pytest.approx(sps.wilcoxon(np.full(6, v)).pvalue) and p < 0.05


def test_convergence_test_counts_a_trial_that_never_settles_as_budget_plus_a_chunk():
    a = {"chunk": 100, "rows": [{"converged_episode": v} for v in
                                (300.0, 500.0, np.inf, 200.0, 400.0, 100.0)]}
    b = {"chunk": 100, "rows": [{"converged_episode": v} for v in
                                (900.0, 700.0, 800.0, np.nan, 600.0, 250.0)]}
    t = st.convergence_test(a, b, budget=1000)
    x = np.array([300.0, 500.0, 1100.0, 200.0, 400.0, 100.0])
    y = np.array([900.0, 700.0, 800.0, 1100.0, 600.0, 250.0])
    d = x - y  # -600 -200 +300 -900 -200 -150
    assert t["median_a"] == pytest.approx(np.median(x)) and t["median_a"] == 350.0
    assert t["median_b"] == pytest.approx(750.0)
    assert t["mean_diff"] == pytest.approx(d.mean())
    assert (t["a_faster"], t["b_faster"]) == (5, 1)
    assert t["p"] == pytest.approx(sps.wilcoxon(d).pvalue)
    other = {"chunk": 50, "rows": [{"settled_episode": v, "converged_episode": 0.0}
                                   for v in (10.0, np.inf)]}
    s2 = st.convergence_test(other, other, budget=500, key="settled_episode")
    assert s2["median_a"] == pytest.approx((10.0 + 550.0) / 2)
    tie = {"chunk": 100, "rows": a["rows"] + [{"converged_episode": 700.0}]}
    tb = {"chunk": 100, "rows": b["rows"] + [{"converged_episode": 700.0}]}
    t3 = st.convergence_test(tie, tb, budget=1000)
    assert (t3["a_faster"], t3["b_faster"]) == (5, 1)  # a tie counts for neither
    same = st.convergence_test(a, a, budget=1000)
    assert same["p"] == 1.0 and same["mean_diff"] == 0.0


# ------------------------------------------------------------------ paired + bootstrap
def test_paired_bootstraps_the_differences_not_one_arm():
    """y spreads widely over the scenarios and x follows it closely: the CI of the mean
    difference is narrow around it, where a CI of either arm would be tens wide."""
    rng = np.random.default_rng(5)
    y = rng.uniform(0.0, 100.0, 20)
    d = np.array([1.0, 3.0, -1.0, 2.0, 4.0, 0.5, 2.5, 1.5, 3.5, -0.5,
                  2.0, 1.0, 3.0, 2.0, 0.0, 1.0, 2.0, 4.5, -1.5, 2.5])
    x = y + d
    t = st.paired(x, y, seed=11)
    ref = sps.bootstrap((d,), np.mean, random_state=np.random.default_rng(11),
                        **st.BOOTSTRAP).confidence_interval
    assert st.BOOTSTRAP == dict(n_resamples=9999, confidence_level=0.95, method="percentile")
    assert (t["ci_low"], t["ci_high"]) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert t["mean_difference"] == pytest.approx(d.mean())
    assert t["ci_low"] < d.mean() < t["ci_high"]
    assert t["ci_high"] - t["ci_low"] < 3.0 and t["ci_low"] > 0.0
    assert t["p"] == pytest.approx(st.wilcoxon_p(d))
    assert t["n"] == 20
    # fewer is better by default: x above y loses; with higher_better it wins
    assert (t["wins"], t["losses"]) == ((d < 0).sum(), (d > 0).sum())
    up = st.paired(x, y, seed=11, higher_better=True)
    assert (up["wins"], up["losses"]) == ((d > 0).sum(), (d < 0).sum())
    flip = st.paired(y, x, seed=11)
    assert flip["mean_difference"] == pytest.approx(-d.mean())


def test_paired_bootstraps_whenever_the_differences_differ():
    """Differences that rise from the first (each at least ``d[0]``) still vary: the
    CI is the bootstrap's, not the first difference."""
    d = np.array([0.5, 1.0, 2.0, 3.0, 3.5, 4.0])
    t = st.paired(d + 10.0, np.full(6, 10.0), seed=2)
    ref = sps.bootstrap((d,), np.mean, random_state=np.random.default_rng(2),
                        **st.BOOTSTRAP).confidence_interval
    assert (t["ci_low"], t["ci_high"]) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert t["ci_low"] < t["ci_high"]


def test_paired_with_every_difference_the_same():
    t = st.paired([5.0] * 6, [3.0] * 6, seed=0)
    assert (t["ci_low"], t["ci_high"], t["mean_difference"]) == (2.0, 2.0, 2.0)
    assert t["p"] == pytest.approx(2 / 64)  # all six ranks positive, exact
    assert (t["wins"], t["losses"]) == (0, 6)
    one = st.paired([3.0], [1.0], seed=0, higher_better=True)  # a single scenario
    assert (one["ci_low"], one["ci_high"], one["p"], one["wins"], one["n"]) == (
        2.0, 2.0, pytest.approx(1.0), 1, 1)
    z = st.paired([1.0, 2.0], [1.0, 2.0], seed=0)
    assert (z["p"], z["ci_low"], z["ci_high"], z["wins"], z["losses"]) == (1.0, 0.0, 0.0, 0, 0)


# ------------------------------------------------------------------ Holm
def test_holm_adjusts_each_test_on_its_own_row():
    """p = (0.04, 0.001, 0.01, 0.3): sorted 0.001 x 4, 0.01 x 3, 0.04 x 2, 0.3 x 1 (each
    at least the one before) = 0.004, 0.03, 0.08, 0.3, written back in input order."""
    tests = [{"name": n, "p": p} for n, p in zip("abcd", (0.04, 0.001, 0.01, 0.3))]
    st.holm(tests)
    assert [t["name"] for t in tests] == list("abcd")
    assert [t["p_holm"] for t in tests] == pytest.approx([0.08, 0.004, 0.03, 0.3])
    assert [t["significant"] for t in tests] == [False, True, True, False]
    quiet = [{"p": 0.02}, {"p": 0.5}, {"p": 0.01}]
    st.holm(quiet, mark=False)
    # 0.01 x 3 = 0.03, 0.02 x 2 = 0.04, 0.5 x 1 = 0.5
    assert [t["p_holm"] for t in quiet] == pytest.approx([0.04, 0.5, 0.03])
    assert all("significant" not in t for t in quiet)
    capped = [{"p": 0.6}, {"p": 0.7}]
    st.holm(capped)
    assert [t["p_holm"] for t in capped] == pytest.approx([1.0, 1.0])
    st.holm([])  # an empty family is nothing to adjust


# ------------------------------------------------------------------ IQM
def test_iqm_is_the_mean_of_the_middle_half():
    assert st.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    assert st.iqm([0, 1, 2, 3, 4, 5, 6, 1000]) == pytest.approx(3.5)
    assert st.iqm([[8, 1], [2, 7], [3, 6], [4, 5]]) == pytest.approx(4.5)  # all values


def test_iqm_ci_is_a_percentile_bootstrap_of_the_iqm():
    x = np.array([0.2, 1.4, 0.9, 1.1, 3.0, 0.8, 1.2, 1.0, 0.95, 1.3])
    m, lo, hi = st.iqm_ci(x, seed=3)
    ref = sps.bootstrap((x,), lambda v, axis=-1: sps.trim_mean(v, 0.25, axis=axis),
                        n_resamples=5000, confidence_level=0.95, method="percentile",
                        random_state=np.random.default_rng(3)).confidence_interval
    assert m == pytest.approx(sps.trim_mean(x, 0.25))
    assert (lo, hi) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert lo < m < hi
    assert st.iqm_ci([2.0, 2.0, 2.0], seed=0) == (2.0, 2.0, 2.0)
    assert st.iqm_ci([1.5], seed=0) == (1.5, 1.5, 1.5)


def test_iqm_stratified_ci_resamples_seeds_within_each_task():
    """The CI from the same generator's draws, each column indexed by its own column of
    row draws, written independently of the module."""
    x = np.array([[0.0, 10.0, 5.0], [1.0, 11.0, 4.0], [2.0, 12.0, 9.0],
                  [100.0, 13.0, 3.0], [3.0, 9.0, 6.0]])
    m, lo, hi = st.iqm_stratified_ci(x, reps=300, seed=4)
    rng = np.random.default_rng(4)
    boots = []
    for _ in range(300):
        rows = rng.integers(0, x.shape[0], size=x.shape)
        sample = np.empty_like(x)
        for j in range(x.shape[1]):
            sample[:, j] = x[rows[:, j], j]
        boots.append(sps.trim_mean(sample.reshape(-1), 0.25))
    assert m == pytest.approx(sps.trim_mean(x.reshape(-1), 0.25))
    assert (lo, hi) == pytest.approx(tuple(np.quantile(boots, [0.025, 0.975])), rel=1e-12)
    wide = st.iqm_stratified_ci(x, reps=300, seed=4, alpha=0.5)
    assert lo <= wide[1] <= wide[2] <= hi
    same = np.tile([[0.5, 0.7]], (5, 1))
    assert st.iqm_stratified_ci(same, reps=50) == pytest.approx((0.6, 0.6, 0.6))


def test_iqm_stratified_ci_defaults_are_the_reports_2000_resamples_of_seed_0():
    """The report calls it with its defaults and prints "2000 resamples"."""
    x = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [100.0, 13.0], [3.0, 9.0]])
    assert st.iqm_stratified_ci(x) == st.iqm_stratified_ci(x, reps=2000, seed=0, alpha=0.05)
    for other in (dict(reps=1999), dict(reps=2001), dict(seed=1)):
        assert st.iqm_stratified_ci(x, **other) != st.iqm_stratified_ci(x), other


def test_mean_quartiles():
    assert st.mean_quartiles([5, 1, 4, 2, 3]) == pytest.approx((3.0, 2.0, 3.0, 4.0))
    assert st.mean_quartiles([0, 10]) == pytest.approx((5.0, 2.5, 5.0, 7.5))


# ------------------------------------------------------------------ one place
def test_reports_compute_their_tests_only_through_the_stats_module():
    """No report module imports scipy.stats or statsmodels itself: every test statistic
    a report prints goes through the functions pinned above."""
    offenders = []
    for path in sorted(REPORTS.glob("*.py")):
        if path.name == "stats.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            if any(n.startswith(("scipy.stats", "statsmodels")) or n == "scipy.stats"
                   for n in names):
                offenders.append(f"{path.name}:{node.lineno}")
    assert not offenders, offenders
