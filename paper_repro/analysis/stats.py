"""Seed statistics: IQM, stratified bootstrap intervals, probability of improvement, rank
tests and the verdict rule. Nothing here knows about runs or claims: arrays in, numbers out.

* **IQM** (:func:`iqm`): the interquartile mean, ``scipy.stats.trim_mean(x, 0.25)``: the mean
  after removing ``floor(n / 4)`` values from each end (rliable's definition; for n < 4 it is the
  plain mean).
* **Stratified bootstrap** (:func:`stratified_bootstrap`): resample the runs with replacement
  within each stratum (one stratum per env, or per algorithm), recompute the statistic; the 95 %
  interval is the 2.5 % and 97.5 % percentiles of :data:`N_BOOT` (10,000) replicates, random
  seed 0 (rliable's percentile method).
* **Probability of improvement** (:func:`probability_of_improvement`): P(X > Y) for a random run
  X of one algorithm and a random run Y of another on the same env, over all seed pairs, ties
  counted 1/2 (the Mann-Whitney U statistic divided by n_x n_y); over several envs, the mean of
  the per-env values (rliable's definition). Its bootstrap resamples X and Y independently within
  each env.
* **Verdict** (:func:`verdict`): "holds" if the 95 % interval of P(target better than baseline)
  lies entirely above 0.5, "does not hold" if entirely below 0.5, otherwise "undecided"; and a
  decided verdict also needs a **rank test to agree** at the two-sided 5 % level (the
  Mann-Whitney U test per task, :func:`mann_whitney_p`; over all tasks a permutation test with
  labels permuted within tasks, :func:`stratified_permutation_p`), and at least
  :data:`MIN_SEEDS` (3) runs per group. The percentile bootstrap alone is anti-conservative with
  few seeds: 2 vs 2 seeds that separate completely give the interval [1, 1] (the exact test:
  p = 1/3), and with two samples from the *same* distribution its interval excludes 0.5 in about
  21 % of cases at 3 seeds, 10 % at 5 and 5 % at 10 (measured here); requiring the rank test
  keeps false verdicts at or below 5 %. With 2 or 3 seeds per algorithm no per-task verdict is
  possible (the exact test cannot go below p = 1/3 and 1/10); rows that pool several tasks or
  algorithms can be decided with fewer seeds each. One-sample claims (the drop is positive) use
  the interval of the IQM against 0 and the Wilcoxon signed-rank test (:func:`wilcoxon_p`).
* **Effect size** (:func:`effect_interval`): how large the difference is, not only which side
  is better. The *relative effect* of target X against baseline Y on a task is the ratio of
  their IQMs minus 1 (``kind="ratio"``, for positive measures), or the difference of their IQMs
  divided by a reference scale of the baseline (``kind="difference"``, for measures that can be
  0 or negative, such as a drop: the scale is then the baseline's undisturbed return); over
  several tasks, the geometric mean of the ratios (minus 1), or the mean of the relative
  differences. Its 95 % and 90 % intervals come from the same stratified bootstrap as P(better).
* **Equivalence** (:func:`equivalence_verdict`): two one-sided tests (TOST) against a margin
  +-m of the relative effect. "equivalent" when the 90 % interval lies inside (-m, m) AND both
  one-sided rank tests of the shifted samples reject at 5 % (:func:`equivalence_p`: Y scaled by
  1 - m and 1 + m, or shifted by -+ m x the scale; the larger of the two p-values), with at least
  :data:`MIN_SEEDS` runs per group: the same "interval and rank test agree" rule as the verdict.
  An undecided row is not a null result; an equivalent one is: the data rule out an effect as
  large as the margin.

These are our own implementations, checked against rliable (Agarwal et al., 2021), the field's
reference, in ``tests/test_stats_vs_rliable.py``: identical point estimates, intervals within
bootstrap noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

ArrayLike = Any  # numbers, a list or an ndarray


N_BOOT = 10_000


CI = 0.95


MIN_SEEDS = 3


LEVEL = 0.05  # the rank test's two-sided level


N_PERM = 10_000


def iqm(x: ArrayLike, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean: drop ``floor(n/4)`` values from each end and average the rest.

    The same as ``scipy.stats.trim_mean(x, 0.25, axis)`` (and rliable's IQM). NaNs are not allowed.
    """
    a = np.sort(np.asarray(x, dtype=float), axis=axis)
    n = a.shape[axis]
    if n == 0:
        raise ValueError("iqm of an empty sample")
    if np.isnan(a).any():
        raise ValueError("iqm: the sample contains NaN")
    k = int(0.25 * n)
    out = np.take(a, np.arange(k, n - k), axis=axis).mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class Interval:
    """A point estimate with a bootstrap interval; ``sizes`` are the sample sizes per stratum."""

    point: float
    lo: float
    hi: float
    sizes: tuple[int, ...]

    @property
    def n_min(self) -> int:
        """The smallest stratum size (what limits the evidence)."""
        return min(self.sizes) if self.sizes else 0


def _as_strata(samples: ArrayLike | Mapping[Any, ArrayLike]) -> list[np.ndarray]:
    items = list(samples.values()) if isinstance(samples, Mapping) else [samples]
    out = []
    for s in items:
        a = np.asarray(s, dtype=float).reshape(-1)
        if a.size == 0:
            raise ValueError("a stratum of the sample is empty")
        if not np.isfinite(a).all():
            raise ValueError("the sample contains NaN or inf")
        out.append(a)
    if not out:
        raise ValueError("no samples")
    return out


def stratified_bootstrap(
    strata: Sequence[np.ndarray],
    statistic: Callable[[list[np.ndarray]], np.ndarray],
    n_boot: int = N_BOOT,
    ci: float = CI,
    seed: int = 0,
) -> Interval:
    """Percentile bootstrap interval of ``statistic`` with resampling inside each stratum.

    ``statistic`` takes a list of arrays, one per stratum, each of shape ``(B, n_m)`` (B samples
    of that stratum's n_m runs), and returns shape ``(B,)``. The point estimate is the statistic
    of the data itself (B = 1); the interval the ``(1-ci)/2`` and ``(1+ci)/2`` quantiles of the
    ``n_boot`` replicates (each stratum resampled with replacement, keeping its size).
    """
    if not 0 < ci < 1:
        raise ValueError(f"ci must be in (0, 1); got {ci}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1; got {n_boot}")
    strata = [np.asarray(s, dtype=float) for s in strata]
    point, reps = bootstrap_replicates(strata, statistic, n_boot, seed)
    lo, hi = np.quantile(reps, [(1 - ci) / 2, (1 + ci) / 2])
    return Interval(point, float(lo), float(hi), tuple(int(s.size) for s in strata))


def bootstrap_replicates(
    strata: Sequence[np.ndarray],
    statistic: Callable[[list[np.ndarray]], np.ndarray],
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[float, np.ndarray]:
    """The statistic of the data and its ``n_boot`` stratified bootstrap replicates (shape
    ``(n_boot,)``), as :func:`stratified_bootstrap` draws them (the same random numbers)."""
    rng = np.random.default_rng(seed)
    point = float(np.asarray(statistic([s[None, :] for s in strata])).reshape(-1)[0])
    boot = [s[rng.integers(0, s.size, size=(n_boot, s.size))] for s in strata]
    return point, np.asarray(statistic(boot), dtype=float).reshape(-1)


def iqm_ci(
    samples: ArrayLike | Mapping[Any, ArrayLike],
    n_boot: int = N_BOOT,
    ci: float = CI,
    seed: int = 0,
) -> Interval:
    """IQM with a stratified-bootstrap interval. ``samples``: one array, or {stratum: array}
    (the IQM is then over all strata pooled, resampling within each)."""
    strata = _as_strata(samples)
    return stratified_bootstrap(
        strata, lambda parts: iqm(np.concatenate(parts, axis=1), axis=1), n_boot, ci, seed
    )


def _poi_matrix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """S(x_i, y_j) = 1 if x_i > y_j, 1/2 if equal, 0 otherwise; x (..., n), y (..., m)."""
    xi, yj = x[..., :, None], y[..., None, :]
    return (xi > yj) + 0.5 * (xi == yj)


def probability_of_improvement(
    x: ArrayLike | Mapping[Any, ArrayLike], y: ArrayLike | Mapping[Any, ArrayLike]
) -> float:
    """P(X > Y) over all pairs of runs (ties 1/2); for {task: runs} mappings, the mean over tasks.

    ``x`` and ``y`` are both arrays, or both mappings with the same keys (tasks).
    """
    xs, ys = _paired_strata(x, y)
    return float(np.mean([_poi_matrix(a, b).mean() for a, b in zip(xs, ys, strict=True)]))


def _paired_strata(x: Any, y: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    if isinstance(x, Mapping) != isinstance(y, Mapping):
        raise TypeError("x and y must both be arrays or both be mappings of tasks")
    if isinstance(x, Mapping):
        if set(x) != set(y):
            raise ValueError(f"x and y have different tasks: {sorted(x)} vs {sorted(y)}")
        keys = list(x)
        return _as_strata({k: x[k] for k in keys}), _as_strata({k: y[k] for k in keys})
    return _as_strata(x), _as_strata(y)


def probability_of_improvement_ci(
    x: ArrayLike | Mapping[Any, ArrayLike],
    y: ArrayLike | Mapping[Any, ArrayLike],
    n_boot: int = N_BOOT,
    ci: float = CI,
    seed: int = 0,
) -> Interval:
    """:func:`probability_of_improvement` with a stratified bootstrap interval: X's runs and Y's
    runs are resampled independently within each task. ``sizes`` lists both groups' sizes."""
    xs, ys = _paired_strata(x, y)
    m = len(xs)

    def stat(parts: list[np.ndarray]) -> np.ndarray:
        per_task = [_poi_matrix(parts[i], parts[m + i]).mean(axis=(-2, -1)) for i in range(m)]
        return np.mean(per_task, axis=0)

    return stratified_bootstrap([*xs, *ys], stat, n_boot, ci, seed)


EXACT_SPLITS = 200_000  # enumerate every split of the pooled runs up to this many


ALTERNATIVES = ("two-sided", "greater", "less")


def _check_alternative(alternative: str) -> None:
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative must be one of {ALTERNATIVES}; got {alternative!r}")


def mann_whitney_p(x: ArrayLike, y: ArrayLike, alternative: str = "two-sided") -> float:
    """Mann-Whitney U p-value of x against y (``alternative``: "two-sided", or "greater" / "less"
    for x stochastically larger / smaller than y); 1 if every value is equal, NaN if a sample is
    empty.

    Without ties, scipy's exact distribution (scipy's own default switches to the normal
    approximation from 8 runs per group, which at 10 vs 10 gives 1.8e-4 where the exact p is
    1.1e-5: too coarse for a multiple-testing correction). With ties, the exact permutation
    p-value over every split of the pooled values (ties counted 1/2 in U) while there are at
    most :data:`EXACT_SPLITS` splits: the normal approximation scipy falls back to can be far off
    at a few seeds ([3, 3, 3] vs [3, 4, 3]: 0.505 against the exact 1).
    """
    from scipy import stats

    _check_alternative(alternative)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0 or y.size == 0:
        return math.nan
    pool = np.concatenate([x, y])
    if np.unique(pool).size == 1:
        return 1.0
    if np.unique(pool).size == pool.size:  # no ties: the exact distribution of U
        method = "exact" if pool.size <= 200 else "asymptotic"
        return float(stats.mannwhitneyu(x, y, alternative=alternative, method=method).pvalue)
    if math.comb(pool.size, x.size) <= EXACT_SPLITS:
        return _exact_tied_u_p(pool, x.size, alternative)
    return float(stats.mannwhitneyu(x, y, alternative=alternative).pvalue)


def _exact_tied_u_p(pool: np.ndarray, n_x: int, alternative: str = "two-sided") -> float:
    """P(|U* - n m / 2| >= |U - n m / 2|) over every assignment of n_x of the pooled values
    to x (the first n_x are the observed x); one-sided: P(U* >= U) or P(U* <= U)."""
    from itertools import combinations

    n = pool.size
    splits = np.array(list(combinations(range(n), n_x)))
    mask = np.zeros((len(splits), n), dtype=bool)
    mask[np.arange(len(splits))[:, None], splits] = True
    s = _poi_matrix(pool, pool)  # S(a, b) for every pair of pooled values
    # U of a split = sum over its x-values a and its y-values b of S(a, b).
    u = np.einsum("ki,ij,kj->k", mask.astype(float), s, (~mask).astype(float))
    if alternative == "greater":  # combinations() starts with the observed split (0..n_x-1)
        return float(np.mean(u >= u[0] - 1e-9))
    if alternative == "less":
        return float(np.mean(u <= u[0] + 1e-9))
    center = n_x * (n - n_x) / 2.0
    obs = abs(u[0] - center)
    return float(np.mean(np.abs(u - center) >= obs - 1e-9))


def stratified_permutation_p(
    x: Mapping[Any, ArrayLike],
    y: Mapping[Any, ArrayLike],
    n_perm: int = N_PERM,
    seed: int = 0,
    alternative: str = "two-sided",
) -> float:
    """Permutation p-value of the mean-over-tasks probability of improvement.

    Under the null hypothesis the two algorithms' runs of a task are exchangeable: the labels
    are permuted within each task, ``n_perm`` times, and p = (1 + #{|P* - 1/2| >= |P - 1/2|}) /
    (1 + n_perm) (the rank test behind the all-tasks rows; with one task it approximates
    :func:`mann_whitney_p`). One-sided ("greater" / "less"): #{P* >= P} or #{P* <= P}.
    """
    _check_alternative(alternative)
    xs, ys = _paired_strata(x, y)
    rng = np.random.default_rng(seed)
    obs = float(np.mean([_poi_matrix(a, b).mean() for a, b in zip(xs, ys, strict=True)]))
    perm = np.zeros(n_perm)
    for a, b in zip(xs, ys, strict=True):
        pool = np.concatenate([a, b])
        idx = np.argsort(rng.random((n_perm, pool.size)), axis=1)
        shuffled = pool[idx]
        perm += _poi_matrix(shuffled[:, : a.size], shuffled[:, a.size :]).mean(axis=(1, 2))
    perm = perm / len(xs)
    if alternative == "greater":
        hits = np.sum(perm >= obs - 1e-12)
    elif alternative == "less":
        hits = np.sum(perm <= obs + 1e-12)
    else:
        hits = np.sum(np.abs(perm - 0.5) >= abs(obs - 0.5) - 1e-12)
    return float((1 + hits) / (1 + n_perm))


def wilcoxon_p(d: ArrayLike) -> float:
    """Two-sided Wilcoxon signed-rank p-value of ``d`` against 0 (scipy; exact for small samples
    without ties or zeros); 1 if every value is 0, NaN if empty."""
    from scipy import stats

    d = np.asarray(d, dtype=float).reshape(-1)
    if d.size == 0:
        return math.nan
    if np.all(d == 0):
        return 1.0
    return float(stats.wilcoxon(d, alternative="two-sided").pvalue)


def verdict(
    lo: float,
    hi: float,
    n_min: int,
    threshold: float = 0.5,
    min_seeds: int = MIN_SEEDS,
    p_value: float | None = None,
    level: float = LEVEL,
) -> str:
    """'holds' / 'does not hold' / 'undecided' / 'no data' (see the module notes).

    'holds' if ``lo > threshold``, 'does not hold' if ``hi < threshold`` (both strict), else
    'undecided'. A decided verdict also needs the rank test to agree (``p_value < level``, when
    a p-value is given; NaN counts as no agreement) and at least ``min_seeds`` runs in the
    smallest group. 'no data' when the interval is NaN or a group is empty.
    """
    if n_min <= 0 or not (np.isfinite(lo) and np.isfinite(hi)):
        return "no data"
    if lo > hi:
        raise ValueError(f"interval lower end {lo} is above its upper end {hi}")
    if n_min < min_seeds:
        return "undecided"
    if p_value is not None and not (np.isfinite(p_value) and p_value < level):
        return "undecided"
    if lo > threshold:
        return "holds"
    if hi < threshold:
        return "does not hold"
    return "undecided"


def verdict_text(v: str, n_min: int, per_seed: bool = True) -> str:
    """The verdict as a sentence: 'undecided at 2 seeds' for an undecided one, or with
    ``per_seed=False`` (a test over one group of values, such as one per algorithm or one per
    run, not seeds of two cells) 'undecided at n = 8'."""
    if v != "undecided":
        return v
    if not per_seed:
        return f"undecided at n = {n_min}"
    return f"undecided at {n_min} seed{'s' if n_min != 1 else ''}"


# -- how large: effect sizes and equivalence ---------------------------------------------------
EFFECT_KINDS = ("ratio", "difference")

MARGIN = 0.10  # the default smallest relative effect of interest (+-10 % of the baseline)


@dataclass(frozen=True)
class Effect:
    """A relative effect (module notes) with its 95 % (``lo``, ``hi``) and 90 % (``lo90``,
    ``hi90``) stratified-bootstrap intervals; ``kind`` is "ratio" or "difference"."""

    kind: str
    point: float
    lo: float
    hi: float
    lo90: float
    hi90: float
    sizes: tuple[int, ...]

    @property
    def n_min(self) -> int:
        return min(self.sizes) if self.sizes else 0


def _references(ys: list[np.ndarray], kind: str, scale: Any) -> np.ndarray:
    """The per-task reference of a difference: ``scale`` (a number, a list or {task: number}
    in the order of the tasks), or the |IQM| of the baseline's runs."""
    if kind == "ratio":
        return np.ones(len(ys))
    if scale is None:
        ref = np.array([abs(float(iqm(y))) for y in ys])
    elif isinstance(scale, Mapping):
        ref = np.array([float(v) for v in scale.values()])
    else:
        ref = np.asarray(scale, dtype=float).reshape(-1)
    if ref.size != len(ys):
        raise ValueError(f"scale has {ref.size} values for {len(ys)} tasks")
    if not (np.isfinite(ref).all() and (ref > 0).all()):
        raise ValueError(f"the reference scale of a difference must be positive; got {ref}")
    return ref


def effect_interval(
    x: ArrayLike | Mapping[Any, ArrayLike],
    y: ArrayLike | Mapping[Any, ArrayLike],
    kind: str = "ratio",
    scale: Any = None,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Effect:
    """The relative effect of X against Y with 95 % and 90 % intervals (module notes).

    ``kind="ratio"``: IQM(x) / IQM(y) - 1 per task (every value of both must be positive);
    over several tasks, the geometric mean of the ratios, minus 1. ``kind="difference"``:
    (IQM(x) - IQM(y)) / scale per task, ``scale`` the reference of each task (default: |IQM(y)|
    of the data, held fixed); over several tasks, the mean. X's and Y's runs are resampled
    independently within each task, ``n_boot`` times (seed ``seed``), as for P(better).
    """
    if kind not in EFFECT_KINDS:
        raise ValueError(f"kind must be one of {EFFECT_KINDS}; got {kind!r}")
    xs, ys = _paired_strata(x, y)
    m = len(xs)
    if kind == "ratio" and any((a <= 0).any() for a in (*xs, *ys)):
        raise ValueError("a ratio of IQMs needs positive values; use kind='difference'")
    ref = _references(ys, kind, scale)

    def stat(parts: list[np.ndarray]) -> np.ndarray:
        ix = [iqm(parts[i], axis=1) for i in range(m)]
        iy = [iqm(parts[m + i], axis=1) for i in range(m)]
        if kind == "ratio":
            return np.exp(np.mean([np.log(a / b) for a, b in zip(ix, iy, strict=True)], axis=0)) - 1
        return np.mean([(a - b) / r for a, b, r in zip(ix, iy, ref, strict=True)], axis=0)

    point, reps = bootstrap_replicates([*xs, *ys], stat, n_boot, seed)
    lo, lo90, hi90, hi = (float(q) for q in np.quantile(reps, [0.025, 0.05, 0.95, 0.975]))
    return Effect(kind, point, lo, hi, lo90, hi90, tuple(int(a.size) for a in (*xs, *ys)))


def equivalence_p(
    x: ArrayLike | Mapping[Any, ArrayLike],
    y: ArrayLike | Mapping[Any, ArrayLike],
    margin: float = MARGIN,
    kind: str = "ratio",
    scale: Any = None,
    n_perm: int = N_PERM,
    seed: int = 0,
) -> float:
    """The p-value of two one-sided rank tests (TOST) of "the effect lies inside +-margin".

    Lower test: X against Y moved to the margin's lower edge (``(1 - margin) * y`` for a ratio,
    ``y - margin * scale`` for a difference), H1 "X is larger"; upper test: against the upper
    edge, H1 "X is smaller". Each is exact Mann-Whitney on one task and the permutation test
    within tasks on several (:func:`stratified_permutation_p`). Returns the larger p (both must
    reject); NaN when a group is empty.
    """
    if not 0 < margin < 1:
        raise ValueError(f"margin must be in (0, 1); got {margin}")
    if kind not in EFFECT_KINDS:
        raise ValueError(f"kind must be one of {EFFECT_KINDS}; got {kind!r}")
    xs, ys = _paired_strata(x, y)
    ref = _references(ys, kind, scale)

    def edge(sign: float) -> list[np.ndarray]:
        if kind == "ratio":
            return [(1 + sign * margin) * b for b in ys]
        return [b + sign * margin * r for b, r in zip(ys, ref, strict=True)]

    ps = []
    for sign, alternative in ((-1.0, "greater"), (1.0, "less")):
        ye = edge(sign)
        if len(xs) == 1:
            ps.append(mann_whitney_p(xs[0], ye[0], alternative))
        else:
            keys = range(len(xs))
            ps.append(
                stratified_permutation_p(
                    dict(zip(keys, xs, strict=True)), dict(zip(keys, ye, strict=True)),
                    n_perm=n_perm, seed=seed, alternative=alternative,
                )
            )  # fmt: skip
    return float(max(ps))


def equivalence_verdict(
    lo90: float,
    hi90: float,
    n_min: int,
    margin: float = MARGIN,
    min_seeds: int = MIN_SEEDS,
    p_value: float | None = None,
    level: float = LEVEL,
) -> str:
    """'equivalent' / 'not shown' / 'no data': equivalent when the 90 % interval of the relative
    effect lies strictly inside (-margin, margin), the TOST p-value (:func:`equivalence_p`, when
    given) is below ``level`` and the smallest group has at least ``min_seeds`` runs."""
    if n_min <= 0 or not (np.isfinite(lo90) and np.isfinite(hi90)):
        return "no data"
    if lo90 > hi90:
        raise ValueError(f"interval lower end {lo90} is above its upper end {hi90}")
    if n_min < min_seeds:
        return "not shown"
    if p_value is not None and not (np.isfinite(p_value) and p_value < level):
        return "not shown"
    return "equivalent" if (-margin < lo90 and hi90 < margin) else "not shown"


# -- an ordered alternative: a trend over dose levels -------------------------------------------
def jonckheere_terpstra(groups: Sequence[ArrayLike]) -> float:
    """The Jonckheere-Terpstra statistic of groups in their order: J = sum over pairs of groups
    i < j of #{(a in i, b in j): b > a} (+ 1/2 per tie). Large J: values rise with the order."""
    gs = [np.asarray(g, dtype=float).reshape(-1) for g in groups]
    return float(
        sum(_poi_matrix(gs[j], gs[i]).sum() for i in range(len(gs)) for j in range(i + 1, len(gs)))
    )


def jonckheere_terpstra_p(
    groups: Sequence[ArrayLike], n_perm: int = N_PERM, seed: int = 0, alternative: str = "two-sided"
) -> float:
    """Permutation p-value of the Jonckheere-Terpstra trend test (:func:`jonckheere_terpstra`).

    Under the null hypothesis every run is exchangeable across the ordered groups (no effect of
    the level): the group labels are permuted ``n_perm`` times, keeping the group sizes, and
    p = (1 + #{as extreme}) / (1 + n_perm). "greater": values rise with the order; "less":
    they fall; "two-sided": |J - E J| at least as large as observed, E J = sum_{i<j} n_i n_j / 2.
    Exact for ties (they count 1/2, as in the statistic).
    """
    _check_alternative(alternative)
    gs = [np.asarray(g, dtype=float).reshape(-1) for g in groups]
    if len(gs) < 2 or any(g.size == 0 for g in gs):
        raise ValueError("the trend test needs at least two non-empty groups")
    if any(not np.isfinite(g).all() for g in gs):
        raise ValueError("the trend test's values contain NaN or inf")
    pool = np.concatenate(gs)
    sizes = [g.size for g in gs]
    label = np.repeat(np.arange(len(gs)), sizes)
    s = _poi_matrix(pool, pool).T  # s[a, b] = S(pool[b] > pool[a])
    rng = np.random.default_rng(seed)
    perms = np.argsort(rng.random((n_perm, pool.size)), axis=1)
    labels = label[perms]  # (n_perm, N): the group of each pooled value in each permutation
    below = np.zeros((n_perm, pool.size))
    stat = np.zeros(n_perm)
    for k in range(len(gs)):
        mine = (labels == k).astype(float)
        stat += np.einsum("pa,ab,pb->p", below, s, mine)  # pairs (earlier group, group k)
        below += mine
    obs = jonckheere_terpstra(gs)
    centre = sum(sizes[i] * sizes[j] for i in range(len(gs)) for j in range(i + 1, len(gs))) / 2
    if alternative == "greater":
        hits = np.sum(stat >= obs - 1e-9)
    elif alternative == "less":
        hits = np.sum(stat <= obs + 1e-9)
    else:
        hits = np.sum(np.abs(stat - centre) >= abs(obs - centre) - 1e-9)
    return float((1 + hits) / (1 + n_perm))


def spearman_permutation_p(
    x: ArrayLike, y: ArrayLike, n_perm: int = 100_000, seed: int = 0, exact_up_to: int = 9
) -> float:
    """Two-sided permutation p-value of Spearman's rho of ``x`` against ``y`` (average ranks
    for ties): every permutation of ``y`` up to ``exact_up_to`` points, else ``n_perm`` random
    ones, p = (1 + #{|rho*| >= |rho|}) / (1 + n_perm). NaN for fewer than 3 points."""
    from itertools import permutations

    from scipy import stats

    x, y = np.asarray(x, float).reshape(-1), np.asarray(y, float).reshape(-1)
    if x.size != y.size:
        raise ValueError(f"x and y differ in length: {x.size} and {y.size}")
    n = x.size
    if n < 3:
        return math.nan
    rx, ry = stats.rankdata(x), stats.rankdata(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    norm = math.sqrt((rx @ rx) * (ry @ ry))
    if norm == 0:
        return 1.0  # a constant: no ordering to test
    obs = abs(rx @ ry) / norm
    if n <= exact_up_to:
        perms = ry[np.array(list(permutations(range(n))))]
        return float(np.mean(np.abs(perms @ rx) / norm >= obs - 1e-12))
    rng = np.random.default_rng(seed)
    hits = 0
    for start in range(0, n_perm, 10_000):  # in blocks: n_perm x n floats at once is large
        k = min(10_000, n_perm - start)
        perms = ry[np.argsort(rng.random((k, n)), axis=1)]
        hits += int(np.sum(np.abs(perms @ rx) / norm >= obs - 1e-12))
    return float((1 + hits) / (1 + n_perm))


def within_strata_spearman(
    x: ArrayLike, y: ArrayLike, strata: ArrayLike, n_perm: int = 100_000, seed: int = 0
) -> tuple[float, float]:
    """Spearman's rho of ``x`` against ``y`` within strata, and its two-sided permutation p.

    Each stratum's points are ranked on their own and the ranks centred on the stratum's mean,
    so a stratum that is higher in both ``x`` and ``y`` (a task whose dynamics set both) adds
    nothing; rho is the correlation of the pooled centred ranks. Under the null hypothesis ``y``
    is exchangeable within each stratum: it is permuted there, ``n_perm`` times, and p = (1 +
    #{|rho*| >= |rho|}) / (1 + n_perm). Strata of fewer than 2 points are dropped. Returns
    (NaN, NaN) for fewer than 3 points left."""
    from scipy import stats

    x, y = np.asarray(x, float).reshape(-1), np.asarray(y, float).reshape(-1)
    labels = np.asarray(strata).reshape(-1)
    if not x.size == y.size == labels.size:
        raise ValueError(f"x, y and strata differ in length: {x.size}, {y.size}, {labels.size}")
    groups = [np.flatnonzero(labels == s) for s in dict.fromkeys(labels.tolist())]
    groups = [g for g in groups if g.size >= 2]
    if sum(g.size for g in groups) < 3:
        return math.nan, math.nan

    def centred(v: np.ndarray, g: np.ndarray) -> np.ndarray:
        r = stats.rankdata(v[g])
        return r - r.mean()

    rx = np.concatenate([centred(x, g) for g in groups])
    ry = np.concatenate([centred(y, g) for g in groups])
    norm = math.sqrt((rx @ rx) * (ry @ ry))
    if norm == 0:
        return math.nan, 1.0  # constant within every stratum: no ordering to test
    obs = float(rx @ ry) / norm
    rng = np.random.default_rng(seed)
    offsets = np.cumsum([0, *(g.size for g in groups)])
    hits = 0
    for start in range(0, n_perm, 10_000):  # in blocks, as spearman_permutation_p
        k = min(10_000, n_perm - start)
        perm = np.concatenate(
            [
                ry[a:b][np.argsort(rng.random((k, b - a)), axis=1)]
                for a, b in zip(offsets[:-1], offsets[1:], strict=True)
            ],
            axis=1,
        )
        hits += int(np.sum(np.abs(perm @ rx) / norm >= abs(obs) - 1e-12))
    return obs, float((1 + hits) / (1 + n_perm))


# -- many questions at once -------------------------------------------------------------------
# A family is a set of verdict rows that answer one question together (for the claims: one
# claim x one comparison, over tasks, metrics and disturbances, with its pooled row; see
# paper_repro.analysis.claims.claim_family). Within a family the rank tests' p-values are
# adjusted by Holm's step-down method, which controls the family-wise error rate (the chance of
# one or more false verdicts in the family) at LEVEL whatever the dependence between its rows.
# We control the family-wise rate rather than the false discovery rate (Benjamini-Hochberg)
# because a family is one claim of the paper: a reader takes any decided row as "the claim holds
# there", so one false row is already a wrong answer, and the families are small enough (6-40
# rows) for the stricter control to be affordable where the data are strong.
SUGGESTIVE = {"holds": "suggestive: holds", "does not hold": "suggestive: does not hold"}


def holm_adjust(p: ArrayLike) -> np.ndarray:
    """Holm's step-down adjusted p-values, in the input's order; NaN entries (rows without a
    test) stay NaN and do not count as questions.

    With the m finite p-values sorted, p_(1) <= ... <= p_(m): adj_(i) = max_{j <= i} min(1,
    (m - j + 1) p_(j)). A row is rejected at level a exactly when Holm's procedure rejects it.
    """
    p = np.asarray(p, dtype=float).reshape(-1)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(scaled)
    return out


def corrected_verdict(raw: str, p_adjusted: float, level: float = LEVEL) -> str:
    """A row's verdict after the correction: a decided raw verdict stands if its adjusted
    p-value is below ``level``, and is only *suggestive* otherwise; other verdicts pass through.
    """
    if raw in SUGGESTIVE:
        return raw if (np.isfinite(p_adjusted) and p_adjusted < level) else SUGGESTIVE[raw]
    return raw


SUGGESTIVE_EQUIVALENT = "suggestive: equivalent"


def corrected_equivalence(raw: str, p_adjusted: float, level: float = LEVEL) -> str:
    """An 'equivalent' row after its family's correction of the TOST p-values: it stands if
    the adjusted p is below ``level``, else it is only suggestive; others pass through."""
    if raw == "equivalent":
        return raw if (np.isfinite(p_adjusted) and p_adjusted < level) else SUGGESTIVE_EQUIVALENT
    return raw


def null_equivalence_rates(
    population: ArrayLike,
    n: int,
    ratios: Sequence[float] = (1.0, 1.0 + MARGIN, 1.3),
    margin: float = MARGIN,
    n_pairs: int = 200,
    n_boot: int = 1000,
    seed: int = 0,
    jitter: float = 0.1,
) -> dict[float, float]:
    """How often :func:`equivalence_verdict` says "equivalent" when the truth is known.

    For each true ratio r in ``ratios``, ``n_pairs`` pairs of ``n`` runs: Y drawn from
    ``population`` (positive values, e.g. one algorithm's final returns on one task) by the
    smoothed bootstrap of :func:`null_verdict_rates`, X the same way times r. At r = 1 the
    share is the test's power; at r = 1 + margin (the margin's edge) it is the false-equivalence
    rate, which the two one-sided tests keep at or below 5 %; beyond the margin it should be ~0.
    Returns {r: share of pairs called equivalent}.
    """
    pop = np.asarray(population, dtype=float).reshape(-1)
    if pop.size < 2 or (pop <= 0).any():
        raise ValueError("the population needs at least 2 positive values")
    rng = np.random.default_rng(seed)
    sd = float(pop.std()) or 1.0
    out = {}
    for r in ratios:
        hits = 0
        for _ in range(n_pairs):
            y = np.abs(rng.choice(pop, n) + rng.normal(0.0, jitter * sd, n))
            x = r * np.abs(rng.choice(pop, n) + rng.normal(0.0, jitter * sd, n))
            e = effect_interval(x, y, "ratio", n_boot=n_boot, seed=int(rng.integers(2**31)))
            p = equivalence_p(x, y, margin, "ratio")
            hits += equivalence_verdict(e.lo90, e.hi90, n, margin, p_value=p) == "equivalent"
        out[float(r)] = hits / n_pairs
    return out


def null_verdict_rates(
    population: ArrayLike | Sequence[ArrayLike],
    n: int,
    family_size: int,
    n_families: int = 200,
    n_boot: int = 1000,
    seed: int = 0,
    jitter: float = 0.1,
) -> dict[str, float]:
    """How often the verdict rule decides a row between two *identical* algorithms.

    Each row draws two groups of ``n`` runs from a population (runs of one task, centred per
    algorithm: the spread real runs have) by a smoothed bootstrap (with replacement, plus
    normal noise of ``jitter`` times the population's standard deviation, so that draws do not
    tie), and applies :func:`verdict` with the Mann-Whitney test; ``family_size`` such rows make
    a family. ``population`` is one array, or a list of them (one per task): row r of a family
    draws from population r mod their number, as a family's rows span the tasks. Returns the share of rows
    decided (``per_row``), and the share of families with at least one decided row without a
    correction (``per_family_raw``) and after :func:`holm_adjust` (``per_family_holm``); under
    this global null every decided row is a false verdict.
    """
    many = isinstance(population, list | tuple) and np.ndim(population[0]) == 1
    pops = [np.asarray(q, dtype=float).reshape(-1) for q in (population if many else [population])]
    if any(q.size < 2 for q in pops):
        raise ValueError("every population needs at least 2 values")
    rng = np.random.default_rng(seed)
    sds = [float(q.std()) or 1.0 for q in pops]
    decided = np.zeros((n_families, family_size), dtype=bool)
    p = np.ones((n_families, family_size))
    for f in range(n_families):
        for r in range(family_size):
            pop, sd = pops[r % len(pops)], sds[r % len(pops)]
            x = rng.choice(pop, n) + rng.normal(0.0, jitter * sd, n)
            y = rng.choice(pop, n) + rng.normal(0.0, jitter * sd, n)
            iv = probability_of_improvement_ci(x, y, n_boot=n_boot, seed=int(rng.integers(2**31)))
            p[f, r] = mann_whitney_p(x, y)
            v = verdict(iv.lo, iv.hi, n, 0.5, p_value=p[f, r])
            decided[f, r] = v in SUGGESTIVE
    holm = np.array([holm_adjust(row) for row in p]) < LEVEL
    return {
        "per_row": float(decided.mean()),
        "per_family_raw": float(decided.any(axis=1).mean()),
        "per_family_holm": float((decided & holm).any(axis=1).mean()),
    }
