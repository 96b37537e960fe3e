"""The statistics of a study: per arm, per comparison, and the verdict of its rule.

With ``n`` seeds per arm and final scores ``x_1..x_n`` (each seed's ``score_100`` at the last
episode every seed of the arm reached):

- **per arm**: n, mean, sample std (ddof 1), and the interquartile mean with a 95% stratified
  bootstrap interval, both from rliable (Agarwal et al. 2021, "Deep RL at the edge of the
  statistical precipice"). rliable's IQM is scipy's ``trim_mean(x, 0.25)``: it trims
  ``floor(n/4)`` seeds from each end, so with 3 seeds it trims none and is the mean. A bootstrap
  interval of 3 seeds is at most the seeds' range: it says little, and the tables print n.
- **per comparison** (arm a against arm b): the difference of means ``d = mean(a) - mean(b)``;
  Welch's t interval at ``1 - level`` and its two-sided p (``scipy.stats.ttest_ind`` with
  ``equal_var=False``); the exact two-sided permutation p of ``d`` over every split of the
  ``n_a + n_b`` scores (``scipy.stats.permutation_test``; with 3 against 3 it cannot go below
  2/20 = 0.1); and the probability of improvement ``P(a > b)`` (ties count half) with rliable's
  stratified bootstrap interval.
- **verdict**: see :class:`serlfd_cli.studies.schema.Rule`.

Every bootstrap draws from ``BOOTSTRAP_SEED`` anew for that call, so a table is the same on every
build and does not depend on which other rows it holds. rliable 1.2's bootstraps draw their
resamples from numpy's *global* generator (``np.random.choice`` in ``update_indices``), whatever
``random_state`` they are given; :func:`_seeded` seeds that generator for the call and puts its
state back afterwards.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

from serlfd_cli.studies.schema import Rule

BOOTSTRAP_SEED = 20240220
BOOTSTRAP_REPS = 2_000
VERDICTS = ("holds", "fails", "undecided")


@dataclass(frozen=True)
class ArmStats:
    n: int
    mean: float
    std: float
    iqm: float
    iqm_low: float
    iqm_high: float


@dataclass(frozen=True)
class ComparisonStats:
    n_a: int
    n_b: int
    diff: float
    ci_low: float
    ci_high: float
    p_welch: float
    p_permutation: float
    p_improvement: float
    pi_low: float
    pi_high: float
    verdict: str

    def p(self, rule: Rule) -> float:
        """The p of the rule's test."""
        return self.p_welch if rule.test == "welch" else self.p_permutation


def _rng() -> np.random.RandomState:
    return np.random.RandomState(BOOTSTRAP_SEED)


@contextlib.contextmanager
def _quiet():
    """arch (under rliable) warns that ``random_state`` is deprecated on every bootstrap."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        yield


@contextlib.contextmanager
def _seeded():
    """A bootstrap of rliable's, quiet and drawn from ``BOOTSTRAP_SEED``: numpy's global generator
    (the one rliable samples from) is seeded for the call and given back its state after."""
    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with _quiet():
            yield
    finally:
        np.random.set_state(state)


def arm_stats(scores: np.ndarray) -> ArmStats:
    from rliable import library as rly
    from rliable import metrics

    x = np.asarray(scores, dtype=float).ravel()
    n = x.size
    if n == 0:
        return ArmStats(0, *(math.nan,) * 5)
    iqm = float(metrics.aggregate_iqm(x[:, None]))
    if n == 1:
        return ArmStats(1, float(x[0]), math.nan, iqm, iqm, iqm)
    with _seeded():
        _, intervals = rly.get_interval_estimates(
            {"arm": x[:, None]},
            lambda s: np.array([metrics.aggregate_iqm(s)]),
            reps=BOOTSTRAP_REPS,
            random_state=_rng(),
        )
    low, high = (float(v) for v in intervals["arm"][:, 0])
    return ArmStats(n, float(x.mean()), float(x.std(ddof=1)), iqm, low, high)


def welch(a: np.ndarray, b: np.ndarray, level: float) -> tuple[float, float, float]:
    """(low, high, p) of Welch's t test of mean(a) - mean(b); NaN with fewer than 2 per arm or
    no spread at all."""
    if a.size < 2 or b.size < 2 or (a.std() == 0 and b.std() == 0):
        return math.nan, math.nan, math.nan
    result = sps.ttest_ind(a, b, equal_var=False)
    ci = result.confidence_interval(confidence_level=1 - level)
    return float(ci.low), float(ci.high), float(result.pvalue)


def permutation_p(a: np.ndarray, b: np.ndarray) -> float:
    """The exact two-sided permutation p of the difference of means (NaN below 2 per arm)."""
    if a.size < 2 or b.size < 2:
        return math.nan
    result = sps.permutation_test(
        (a, b),
        lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
        permutation_type="independent",
        alternative="two-sided",
        n_resamples=np.inf,
        vectorized=True,
    )
    return float(result.pvalue)


def rank_p(a: np.ndarray, b: np.ndarray) -> float:
    """The exact two-sided Mann-Whitney U p (scipy; ties would make it approximate, and the
    final scores of different seeds do not tie): a rank test that assumes no normality. NaN
    below 2 per arm."""
    if a.size < 2 or b.size < 2:
        return math.nan
    method = "exact" if len(np.unique(np.concatenate([a, b]))) == a.size + b.size else "asymptotic"
    return float(sps.mannwhitneyu(a, b, alternative="two-sided", method=method).pvalue)


def holm(ps: list[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p values (NaN ones stay NaN, outside it):
    the i-th smallest of m becomes max over j <= i of min(1, (m - j + 1) p_(j))."""
    ranked = sorted((p, i) for i, p in enumerate(ps) if not math.isnan(p))
    m, out, running = len(ranked), [math.nan] * len(ps), 0.0
    for j, (p, i) in enumerate(ranked):
        running = max(running, min(1.0, (m - j) * p))
        out[i] = running
    return out


def probability_of_improvement(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """P(a > b) with its stratified bootstrap interval (rliable)."""
    from rliable import library as rly
    from rliable import metrics

    if a.size < 1 or b.size < 1:
        return math.nan, math.nan, math.nan
    with _seeded():
        point, intervals = rly.get_interval_estimates(
            {"ab": (a[:, None], b[:, None])},
            metrics.probability_of_improvement,
            reps=BOOTSTRAP_REPS,
            random_state=_rng(),
        )
    low, high = (float(v) for v in np.ravel(intervals["ab"]))
    return float(point["ab"]), low, high


def verdict(
    rule: Rule,
    n_a: int,
    n_b: int,
    low: float,
    high: float,
    p: float,
    diff: float,
    margin: float | None = None,
) -> str:
    """``holds``, ``fails`` or ``undecided`` by ``rule`` (see ``Rule``); with a non-inferiority
    ``margin``: holds when the interval lies above ``-margin``, fails when below it."""
    if min(n_a, n_b) < rule.min_seeds or math.isnan(diff):
        return "undecided"
    if margin is not None:
        if not math.isnan(low) and low > -margin:
            return "holds"
        if not math.isnan(high) and high < -margin:
            return "fails"
        return "undecided"
    if rule.test == "welch":
        significant = not math.isnan(low) and low > 0
    else:
        significant = not math.isnan(p) and p < rule.level and diff > 0
    if significant:
        return "holds"
    if not math.isnan(high) and high < rule.min_effect:
        return "fails"
    return "undecided"


def compare(
    a: np.ndarray, b: np.ndarray, rule: Rule, margin: float | None = None
) -> ComparisonStats:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    diff = float(a.mean() - b.mean()) if a.size and b.size else math.nan
    low, high, p_welch = welch(a, b, rule.level)
    p_perm = permutation_p(a, b)
    pi, pi_low, pi_high = probability_of_improvement(a, b)
    p = p_welch if rule.test == "welch" else p_perm
    return ComparisonStats(
        a.size,
        b.size,
        diff,
        low,
        high,
        p_welch,
        p_perm,
        pi,
        pi_low,
        pi_high,
        verdict(rule, a.size, b.size, low, high, p, diff, margin),
    )
