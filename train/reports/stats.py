"""The statistics the study reports print, in one module, each a call of scipy or
statsmodels with the reading the reports need.

=========================  ==============================================================
:func:`two_way_anova`      two-way between-subjects ANOVA, Type III sums of squares
                           (statsmodels ``anova_lm(typ=3)`` over sum-to-zero contrasts)
:func:`levene_test`        Levene's test of equal variances, mean-centred
                           (``scipy.stats.levene(center="mean")``)
:func:`wilcoxon_p`         two-sided Wilcoxon signed-rank p of paired samples
                           (``scipy.stats.wilcoxon``)
:func:`convergence_test`   episodes until converged, condition against condition, paired
                           by seed (medians, mean difference, counts, :func:`wilcoxon_p`)
:func:`paired`             a paired comparison over the same scenarios: mean difference, its
                           percentile-bootstrap CI (``scipy.stats.bootstrap`` over the
                           differences), :func:`wilcoxon_p`, wins and losses
:func:`holm`               Holm's step-down adjustment over a family of tests
                           (statsmodels ``multipletests(method="holm")``), row by row
:func:`iqm`                interquartile mean (``scipy.stats.trim_mean(x, 0.25)``)
:func:`iqm_ci`             :func:`iqm` with a percentile-bootstrap CI over seeds
:func:`iqm_stratified_ci`  :func:`iqm` over seeds x tasks with a stratified bootstrap CI
:func:`mean_quartiles`     mean, first quartile, median and third quartile
=========================  ==============================================================

The tests in ``tests/platform/test_report_statistics.py`` pin every function to values
computed by hand or by another route on data whose answer is known.
"""

from __future__ import annotations

import numpy as np

#: Significance level of the reports' tests.
SIGNIFICANCE = 0.05
#: Bootstrap of the paired mean differences (``scipy.stats.bootstrap``, percentile method).
BOOTSTRAP = dict(n_resamples=9999, confidence_level=0.95, method="percentile")
#: Family-wise error control over every test of a report (statsmodels ``multipletests``).
MULTITEST = "holm"


# ------------------------------------------------------------------ ANOVA, Levene
def two_way_anova(df, dv: str, a: str = "environment", b: str = "condition",
                  robust: str | None = None):
    """Two-way between-subjects ANOVA with Type III sums of squares (statsmodels).

    Sum-to-zero contrasts, so the Type III tests are the textbook (SPSS) ones: each
    effect's sum of squares is the increase of the residual sum of squares when its
    columns are dropped from the full model (on unbalanced cells this differs from the
    sequential Type I and the Type II sums). ``robust="hc3"``: the tests with
    heteroscedasticity-robust covariance. Returns a DataFrame indexed ``a``, ``b``,
    ``a:b``, ``Residual`` with ``sum_sq``, ``df``, ``mean_sq``, ``F``, ``p``.
    """
    import statsmodels.api as sm
    from statsmodels.formula.api import ols

    model = ols(f"{dv} ~ C({a}, Sum) * C({b}, Sum)", data=df).fit()
    table = sm.stats.anova_lm(model, typ=3, robust=robust)
    rename = {f"C({a}, Sum)": a, f"C({b}, Sum)": b, f"C({a}, Sum):C({b}, Sum)": f"{a}:{b}"}
    table = table.rename(index=rename).drop(index="Intercept")
    table = table.rename(columns={"PR(>F)": "p"})
    table["mean_sq"] = table["sum_sq"] / table["df"]
    return table[["sum_sq", "df", "mean_sq", "F", "p"]]


def levene_test(df, dv: str, by: tuple[str, ...] = ("environment", "condition")):
    """Levene's test of equal variances over the cells of ``by``, centred on each cell's
    mean (Levene 1960, as SPSS reports it; scipy's default centre is the median, the
    Brown-Forsythe variant). Returns ``(W, p)``."""
    from scipy import stats

    groups = [g[dv].to_numpy() for _, g in df.groupby(list(by))]
    res = stats.levene(*groups, center="mean")
    return float(res.statistic), float(res.pvalue)


# ------------------------------------------------------------------ paired tests
def wilcoxon_p(x, y=None) -> float:
    """Two-sided Wilcoxon signed-rank p of the paired differences ``x - y`` (or of ``x``
    alone as the differences): ``scipy.stats.wilcoxon`` with zero differences dropped
    (``zero_method="wilcox"``, Wilcoxon's own) and its default method (exact for small
    samples without ties). With every difference zero there is nothing to rank and
    the p is 1."""
    from scipy.stats import wilcoxon

    d = np.asarray(x, float) if y is None else np.asarray(x, float) - np.asarray(y, float)
    if np.all(d == 0):
        return 1.0
    return float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def convergence_test(a: dict, b: dict, budget: int, key: str = "converged_episode") -> dict:
    """Episodes until the greedy route is optimal and stays so, condition ``a`` against
    ``b`` over trials paired by seed (``c["rows"][k][key]``): a trial that never settles
    counts as ``budget`` episodes plus one chunk (``c["chunk"]``; a lower bound on its
    true value). The medians, the mean difference ``a - b``, the trials where ``a`` is
    faster (``a_faster``: fewer episodes) and slower (``b_faster``), and
    :func:`wilcoxon_p` of the paired differences."""

    def vals(c):
        return np.array([r[key] if np.isfinite(r[key])
                         else budget + c["chunk"] for r in c["rows"]], dtype=float)

    x, y = vals(a), vals(b)
    d = x - y
    return dict(median_a=float(np.median(x)), median_b=float(np.median(y)),
                mean_diff=float(d.mean()), a_faster=int((d < 0).sum()),
                b_faster=int((d > 0).sum()), p=wilcoxon_p(d))


def paired(x, y, seed: int, higher_better: bool = False) -> dict:
    """Paired comparison of ``x`` and ``y`` over the same scenarios: the mean difference
    ``x - y``, its 95 % percentile-bootstrap CI (:data:`BOOTSTRAP`; the scenarios are
    resampled as pairs, i.e. the bootstrap runs over the differences, generator
    ``default_rng(seed)``), the two-sided :func:`wilcoxon_p`, and the scenarios where
    ``x`` is better (wins) or worse (losses): larger with ``higher_better``, else
    smaller. With every difference the same the CI is that difference, taken directly
    (the percentile bootstrap of a constant is that constant)."""
    from scipy.stats import bootstrap

    d = np.asarray(x, float) - np.asarray(y, float)
    if np.all(d == d[0]):
        lo = hi = float(d[0])
    else:
        ci = bootstrap((d,), np.mean, random_state=np.random.default_rng(seed), **BOOTSTRAP)
        lo, hi = float(ci.confidence_interval.low), float(ci.confidence_interval.high)
    better = d > 0 if higher_better else d < 0
    worse = d < 0 if higher_better else d > 0
    return {"mean_difference": float(d.mean()), "ci_low": lo, "ci_high": hi,
            "p": wilcoxon_p(d), "wins": int(better.sum()), "losses": int(worse.sum()),
            "n": len(d)}


def holm(tests: list[dict], mark: bool = True) -> None:
    """Holm's step-down adjustment of the ``p`` of every test in ``tests`` (one family),
    written back to the same test as ``p_holm`` (statsmodels ``multipletests``, whose
    adjusted values come in the order of its input); ``mark``: also ``significant``
    (adjusted p below :data:`SIGNIFICANCE`)."""
    from statsmodels.stats.multitest import multipletests

    if not tests:
        return
    rej, p_adj, _, _ = multipletests([t["p"] for t in tests], alpha=SIGNIFICANCE,
                                     method=MULTITEST)
    for t, r, pa in zip(tests, rej, p_adj):
        t["p_holm"] = float(pa)
        if mark:
            t["significant"] = bool(r)


# ------------------------------------------------------------------ aggregates
def iqm(x) -> float:
    """The interquartile mean: the mean of the middle half (``scipy.stats.trim_mean``
    with a quarter cut from each end, over all values)."""
    from scipy import stats

    return float(stats.trim_mean(np.asarray(x, float).reshape(-1), 0.25))


def iqm_ci(x, seed: int, n_resamples: int = 5000) -> tuple[float, float, float]:
    """:func:`iqm` over seeds with a 95 % percentile-bootstrap CI (``scipy.stats.bootstrap``,
    generator ``default_rng(seed)``; one task, so the stratified bootstrap of ``rliable``
    is the plain one over seeds). Fewer than two values, or all equal: the CI is the
    IQM itself."""
    from scipy import stats

    x = np.asarray(x, float)
    m = iqm(x)
    if len(x) < 2 or np.ptp(x) == 0:
        return m, m, m
    res = stats.bootstrap((x,), lambda v, axis=-1: stats.trim_mean(v, 0.25, axis=axis),
                          n_resamples=n_resamples, confidence_level=0.95, method="percentile",
                          random_state=np.random.default_rng(seed))
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high)


def iqm_stratified_ci(scores, reps: int = 2000, seed: int = 0,
                      alpha: float = 0.05) -> tuple[float, float, float]:
    """:func:`iqm` over a (seeds x tasks) score matrix with a stratified bootstrap CI
    (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"; the
    ``rliable`` package's ``aggregate_iqm`` with ``StratifiedBootstrap``: seeds are
    resampled with replacement within each task, the percentile interval of the
    ``reps`` resampled IQMs). Written out here (a dozen lines) rather than adding
    rliable, whose pinned ``arch`` dependency does not install beside this project's
    numpy."""
    x = np.asarray(scores, dtype=float)
    rng = np.random.default_rng(seed)
    n = x.shape[0]
    cols = np.arange(x.shape[1])[None, :]
    # each task (column) resamples its own seeds (rows)
    boots = [iqm(x[rng.integers(0, n, size=x.shape), cols]) for _ in range(reps)]
    lo, hi = np.quantile(boots, [alpha / 2, 1 - alpha / 2])
    return iqm(x), float(lo), float(hi)


def mean_quartiles(v) -> tuple[float, float, float, float]:
    """``(mean, q1, median, q3)`` of ``v`` (numpy's default linear-interpolation
    percentiles)."""
    v = np.asarray(v, float)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return float(v.mean()), float(q1), float(med), float(q3)
