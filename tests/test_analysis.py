"""paper_repro.analysis: statistics against independent computations, loaders on a synthetic
results folder written here, and every experiment notebook run on that folder."""

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from paper_repro.analysis import claims as C
from paper_repro.analysis import results as R
from paper_repro.analysis import stats as S
from paper_repro.analysis import tables as T
from paper_repro.evaluate import COLUMNS, RISK_COLUMNS
from paper_repro.notebooks import notebook_runs

# -- a synthetic results folder -------------------------------------------------------------------
EVAL_COLUMNS = COLUMNS  # exactly what paper_repro.evaluate writes
# What a row was computed from (made-up runs have no files to hash).
SYNTHETIC_IDENTITY = {
    "config_sha256": "synthetic",
    "policy_sha256": "synthetic",
    "policy_steps": 1000,
}
GRIDS = {
    "mass": [0.5, 1.0, 2.0],
    "noise": [0.0, 0.1, 0.2],
    "fgsm": [0.0, 0.1],
    "critic": [0.0, 0.05],
    "mad": [0.0, 0.05],
}
# Returns of the synthetic runs: base[algo][env] + 10 * seed; the disturbance costs
# sensitivity[algo] * size * base (size: |log2 k| for mass, eps / 0.1 otherwise).
BASE = {
    "vpg": {"Hopper-v5": 300.0, "Swimmer-v5": 30.0},
    "ppo": {"Hopper-v5": 1000.0, "Swimmer-v5": 100.0},
    "cppo": {"Hopper-v5": 1200.0, "Swimmer-v5": 150.0},
}
# The paper's other three tasks, for figures with all five (the layout test).
for _algo, _scale in (("vpg", 0.3), ("ppo", 1.0), ("cppo", 1.2)):
    BASE[_algo].update(
        {"Ant-v5": 800 * _scale, "HalfCheetah-v5": 1500 * _scale, "Walker2d-v5": 1100 * _scale}
    )
SENSITIVITY = {"vpg": 0.05, "ppo": 0.3, "cppo": 0.1}
# The discount ablation's 2 x 2, made so that the discount matters and the CVaR term does not:
# both gamma-0.999 configurations score alike and above both gamma-0.99 ones.
ABLATION_LABELS = {
    "ppo": {"algo": "ppo", "gamma": 0.99},
    "cppo-code-gamma0.99": {"algo": "cppo-code", "gamma": 0.99},
    "ppo-gamma0.999": {"algo": "ppo", "gamma": 0.999},
    "cppo-code": {"algo": "cppo-code", "gamma": 0.999},
}
for _label, _cfg in ABLATION_LABELS.items():
    _high = _cfg["gamma"] == 0.999
    BASE.setdefault(
        _label, {"Hopper-v5": 2000.0 if _high else 1000.0, "Swimmer-v5": 200.0 if _high else 100.0}
    )
    SENSITIVITY.setdefault(_label, 0.1 if _high else 0.3)
TRAIN_SECONDS_PER_EPOCH = 6.0  # the progress files' wall time: 60 s per 10-epoch run
EVAL_SECONDS = {**dict.fromkeys(ABLATION_LABELS, 60.0), "vpg": 30.0, "ppo": 90.0, "cppo": 120.0}


def synthetic_return(algo: str, env: str, seed: int, disturbance: str, level: float) -> float:
    size = abs(math.log2(level)) if disturbance in ("mass", "mass-authors") else level / 0.1
    if disturbance == "none":
        size = 0.0
    base = BASE[algo][env] + 10.0 * seed
    return base * (1.0 - SENSITIVITY[algo] * size)


def write_synthetic_results(
    root: Path,
    algos=("vpg", "ppo", "cppo"),
    envs=("Hopper-v5", "Swimmer-v5"),
    seeds=(0, 1, 2),
    epochs: int = 10,
    steps_per_epoch: int = 100,
    unfinished: tuple[str, str, int] | None = ("ppo", "Swimmer-v5", 9),
    config_of: dict[str, dict] | None = None,
) -> Path:
    """A results folder as the sweep writes it, with made-up numbers (see BASE, SENSITIVITY).

    Training returns rise linearly, ``ret(epoch) = base * (epoch + 1) / epochs`` (epoch 0 has no
    complete episode: an empty cell); ``unfinished`` is a run folder without done.json.
    ``config_of`` sets config fields per label (a variant's algorithm and gamma).
    """
    root = Path(root)
    eval_rows = {d: [] for d in ["none", *GRIDS]}
    risk_rows = []
    jobs = []
    todo = [(a, e, s) for e in envs for s in seeds for a in algos]
    if unfinished is not None:
        todo.append(unfinished)
    for algo, env, seed in todo:
        rel = f"runs/{algo}/{env}/seed{seed}"
        rd = root / rel
        rd.mkdir(parents=True)
        (rd / "config.json").write_text(
            json.dumps(
                {
                    "algo": algo,
                    "env_id": env,
                    "seed": seed,
                    "steps_per_epoch": steps_per_epoch,
                    "total_steps": epochs * steps_per_epoch,
                    "gamma": 0.99,
                    **(config_of or {}).get(algo, {}),
                }
            )
        )
        base = BASE[algo][env] + 10.0 * seed
        n_ep = epochs if (algo, env, seed) != unfinished else epochs // 2
        lines = ["epoch,total_steps,ret_mean,ret_std,n_episodes,ret_min,ret_max,eta,lam,time"]
        for ep in range(n_ep):
            ret = "" if ep == 0 else f"{base * (ep + 1) / epochs!r}"
            lo_hi = "," if ep == 0 else f"{base * ep / epochs!r},{base * (ep + 2) / epochs!r}"
            # CPPO's multipliers: lambda doubles each epoch; eta sits at the low end of the
            # returns, except for seed 2, whose eta leaves them for good
            eta, lam = ("", "")
            if (config_of or {}).get(algo, {}).get("algo", algo) == "cppo":
                eta = 1e6 if seed == 2 else base * (ep + 0.5) / epochs
                lam = 0.5 * 2.0**ep
            lines.append(
                f"{ep},{(ep + 1) * steps_per_epoch},{ret},1.0,{0 if ep == 0 else 3},{lo_hi},{eta},{lam},"
                f"{TRAIN_SECONDS_PER_EPOCH * (ep + 1)}"
            )
        (rd / "progress.csv").write_text("\n".join(lines) + "\n")
        if (algo, env, seed) == unfinished:
            continue
        (rd / "done.json").write_text(
            json.dumps({"best_ret_mean": base, "epochs": epochs, "total_steps": epochs * 100})
        )
        jobs.append(
            {
                "id": f"{algo}/{env}/seed{seed}",
                "run_dir": rel,
                "state": "evaluated",
                "eval_seconds": EVAL_SECONDS[algo],
            }
        )
        for d, levels in [("none", [0.0]), *GRIDS.items()]:
            for lv in levels:
                r = synthetic_return(algo, env, seed, d, lv)
                eval_rows[d].append(
                    {
                        "run_dir": rel,
                        "algo": algo,
                        "env_id": env,
                        "seed": seed,
                        "policy": "final",
                        "disturbance": d,
                        "level": lv,
                        "torso_mass": 3.6652 * lv if d == "mass" else np.nan,
                        "episodes": 2,
                        "deterministic": False,
                        "eval_seed": 0,
                        "alpha": 0.9,
                        "ret_mean": r,
                        "ret_std": 1.0,
                        "ret_min": r - 1,
                        "ret_max": r + 1,
                        "ret_cvar": r - 1,
                        "len_mean": 100.0,
                        **SYNTHETIC_IDENTITY,
                    }
                )
        risk_rows.append(
            {
                "run_dir": rel,
                "algo": algo,
                "env_id": env,
                "seed": seed,
                "policy": "final",
                "episodes": 3,
                "ret_mean": base,
                "ret_cvar": base * 0.8,
                "vfr_critic": base * SENSITIVITY[algo] / 10,
                "vfr_mc": base * SENSITIVITY[algo] / 5 + seed,
                "vfr_mc_099": base * SENSITIVITY[algo] / 6 + seed,
                **SYNTHETIC_IDENTITY,
            }
        )
    (root / "eval").mkdir()
    for d, rows in eval_rows.items():
        pd.DataFrame(rows, columns=EVAL_COLUMNS).to_csv(root / "eval" / f"{d}.csv", index=False)
    pd.DataFrame(risk_rows, columns=RISK_COLUMNS).to_csv(root / "risk.csv", index=False)
    (root / "manifest.json").write_text(json.dumps({"profile": "synthetic", "jobs": jobs}))
    return root


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    return write_synthetic_results(tmp_path_factory.mktemp("results") / "synthetic")


PAPER_TASKS = ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5", "Swimmer-v5", "Hopper-v5")


@pytest.fixture(scope="module")
def results5(tmp_path_factory) -> Path:
    """The same on the paper's five tasks (what the figures are laid out for)."""
    return write_synthetic_results(
        tmp_path_factory.mktemp("results5") / "synthetic", envs=PAPER_TASKS
    )


# -- IQM ------------------------------------------------------------------------------------------
def test_iqm_of_known_arrays():
    assert S.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert S.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # order does not matter
    assert S.iqm([0, 0, 0, 0, 100]) == 0.0  # floor(5/4) = 1 cut at each end
    assert S.iqm([1, 2, 3]) == pytest.approx(2.0)  # n < 4: the plain mean
    assert S.iqm([5.0]) == 5.0
    assert S.iqm([-100, 1, 2, 1000]) == pytest.approx(1.5)


def test_iqm_matches_scipy_trim_mean():
    rng = np.random.default_rng(1)
    for n in range(1, 23):
        x = rng.standard_cauchy(n)
        assert S.iqm(x) == pytest.approx(stats.trim_mean(x, 0.25), rel=1e-12, abs=1e-12)
    m = rng.normal(size=(7, 13))
    np.testing.assert_allclose(S.iqm(m, axis=1), stats.trim_mean(m, 0.25, axis=1))
    np.testing.assert_allclose(S.iqm(m, axis=0), stats.trim_mean(m, 0.25, axis=0))


def test_iqm_rejects_empty_and_nan():
    with pytest.raises(ValueError, match="empty"):
        S.iqm([])
    with pytest.raises(ValueError, match="NaN"):
        S.iqm([1.0, np.nan])


# -- bootstrap ------------------------------------------------------------------------------------
def test_bootstrap_interval_covers_the_centre_about_95_percent():
    """IQM of N(mu, 1) samples of 30: the percentile interval covers mu ~95 % of the time."""
    rng = np.random.default_rng(0)
    mu, trials, hits = 3.0, 300, 0
    for t in range(trials):
        x = rng.normal(mu, 1.0, size=30)
        iv = S.iqm_ci(x, n_boot=1000, seed=t)
        assert iv.lo <= iv.point <= iv.hi
        hits += iv.lo <= mu <= iv.hi
    assert 0.88 <= hits / trials <= 0.99


def test_bootstrap_is_stratified_and_reproducible():
    # Resampling within strata keeps their sizes, so the pooled mean of a 0/1 split is constant
    # (an unstratified bootstrap would vary it).
    iv = S.iqm_ci({"a": np.zeros(3), "b": np.ones(5)}, n_boot=500)
    assert iv.sizes == (3, 5) and iv.n_min == 3
    assert iv.lo == iv.hi == pytest.approx(S.iqm(np.r_[np.zeros(3), np.ones(5)]))
    x = np.arange(10.0)
    assert S.iqm_ci(x, seed=3) == S.iqm_ci(x, seed=3)
    assert S.iqm_ci(x, seed=3) != S.iqm_ci(x, seed=4)


def test_bootstrap_percentiles_match_a_direct_computation():
    x = np.array([1.0, 4.0, 2.0, 8.0, 5.0, 7.0])
    iv = S.stratified_bootstrap([x], lambda p: p[0].mean(axis=1), n_boot=2000, seed=5)
    rng = np.random.default_rng(5)
    reps = np.array([x[i].mean() for i in rng.integers(0, x.size, size=(2000, x.size))])
    assert iv.point == pytest.approx(x.mean())
    assert (iv.lo, iv.hi) == pytest.approx(tuple(np.quantile(reps, [0.025, 0.975])))


def test_bootstrap_errors():
    with pytest.raises(ValueError, match="empty"):
        S.iqm_ci({"a": [1.0], "b": []})
    with pytest.raises(ValueError, match="NaN"):
        S.iqm_ci([1.0, np.inf])
    with pytest.raises(ValueError, match="ci"):
        S.stratified_bootstrap([np.ones(3)], lambda p: p[0].mean(axis=1), ci=1.5)


# -- probability of improvement -------------------------------------------------------------------
def test_probability_of_improvement_on_constructed_samples():
    assert S.probability_of_improvement([5, 6, 7], [1, 2]) == 1.0
    assert S.probability_of_improvement([1, 2], [5, 6, 7]) == 0.0
    assert S.probability_of_improvement([3, 3], [3, 3, 3]) == 0.5  # ties count 1/2
    assert S.probability_of_improvement([1, 3], [2]) == 0.5
    assert S.probability_of_improvement([1, 2, 3], [2]) == pytest.approx(0.5)  # 0 + 1/2 + 1
    assert S.probability_of_improvement([4, 1], [2, 3]) == pytest.approx(0.5)
    # Over tasks: the mean of the per-task probabilities.
    p = S.probability_of_improvement({"a": [2, 3], "b": [0]}, {"a": [1], "b": [5]})
    assert p == pytest.approx(0.5)


def test_probability_of_improvement_is_mann_whitney_u():
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = rng.integers(0, 6, size=rng.integers(1, 9)).astype(float)  # ties on purpose
        y = rng.integers(0, 6, size=rng.integers(1, 9)).astype(float)
        u = stats.mannwhitneyu(x, y, alternative="two-sided").statistic
        assert S.probability_of_improvement(x, y) == pytest.approx(u / (x.size * y.size))
        assert S.probability_of_improvement(x, y) + S.probability_of_improvement(
            y, x
        ) == pytest.approx(1.0)


def test_probability_of_improvement_interval():
    iv = S.probability_of_improvement_ci([5, 6, 7], [1, 2], n_boot=300)
    assert (iv.point, iv.lo, iv.hi) == (1.0, 1.0, 1.0)
    assert iv.sizes == (3, 2)
    rng = np.random.default_rng(0)
    x, y = rng.normal(1.0, 1.0, 40), rng.normal(0.0, 1.0, 40)
    iv = S.probability_of_improvement_ci(x, y, n_boot=2000)
    assert 0.5 < iv.lo < iv.point < iv.hi < 1.0
    # true P(X > Y) for N(1,1) vs N(0,1) is Phi(1/sqrt(2)) = 0.760
    assert iv.lo < stats.norm.cdf(1 / math.sqrt(2)) < iv.hi
    with pytest.raises(TypeError):
        S.probability_of_improvement_ci({"a": [1]}, [1])
    with pytest.raises(ValueError, match="different tasks"):
        S.probability_of_improvement({"a": [1]}, {"b": [1]})


# -- verdicts -------------------------------------------------------------------------------------
def test_verdict_rule_edge_cases():
    v = S.verdict
    assert v(0.51, 0.9, 5) == "holds"
    assert v(0.5, 0.9, 10) == "undecided"  # strict: touching 0.5 is not above it
    assert v(0.1, 0.49, 5) == "does not hold"
    assert v(0.1, 0.5, 10) == "undecided"
    assert v(0.3, 0.7, 10) == "undecided"
    assert v(1.0, 1.0, 2) == "undecided"  # too few seeds, however clear the interval
    assert v(1.0, 1.0, 2, min_seeds=2) == "holds"
    assert v(0.0, 0.0, 4, min_seeds=4) == "does not hold"
    # the rank test must agree
    assert v(0.6, 0.9, 10, p_value=0.01) == "holds"
    assert v(0.1, 0.4, 10, p_value=0.049) == "does not hold"
    assert v(0.6, 0.9, 10, p_value=0.05) == "undecided"  # strict: p must be below the level
    assert v(0.6, 0.9, 10, p_value=np.nan) == "undecided"
    assert v(0.6, 0.9, 10, p_value=0.07, level=0.1) == "holds"
    assert v(0.3, 0.7, 10, p_value=0.001) == "undecided"  # the interval still decides
    assert v(np.nan, np.nan, 10) == "no data"
    assert v(0.6, 0.9, 0) == "no data"
    assert v(0.1, 0.2, 5, threshold=0.0) == "holds"  # one-sample claims: interval vs 0
    with pytest.raises(ValueError, match="above"):
        v(0.9, 0.6, 5)
    assert S.verdict_text("undecided", 2) == "undecided at 2 seeds"
    assert S.verdict_text("undecided", 1) == "undecided at 1 seed"
    assert S.verdict_text("holds", 10) == "holds"
    assert S.verdict_text("undecided", 8, per_seed=False) == "undecided at n = 8"
    assert S.verdict_text("holds", 8, per_seed=False) == "holds"


def _two_algos(n: int, gap: float) -> pd.DataFrame:
    rng = np.random.default_rng(n)
    rows = []
    for algo, shift in (("cppo", gap), ("ppo", 0.0)):
        for s in range(n):
            rows.append({"algo": algo, "env_id": "Hopper-v5", "seed": s, "v": shift + rng.normal()})
    return pd.DataFrame(rows)


def test_compare_verdicts_follow_the_evidence():
    assert C.compare(_two_algos(10, 5.0), "v", "cppo", "ppo", ["Hopper-v5"])["verdict"] == "holds"
    assert (
        C.compare(_two_algos(10, -5.0), "v", "cppo", "ppo", ["Hopper-v5"])["verdict"]
        == "does not hold"
    )
    # lower is better: a large value is worse
    assert (
        C.compare(_two_algos(10, 5.0), "v", "cppo", "ppo", ["Hopper-v5"], higher_is_better=False)[
            "verdict"
        ]
        == "does not hold"
    )
    out = C.compare(_two_algos(2, 5.0), "v", "cppo", "ppo", ["Hopper-v5"])
    assert out["poi"] == 1.0 and (out["poi_lo"], out["poi_hi"]) == (1.0, 1.0)
    assert out["verdict_text"] == "undecided at 2 seeds"
    assert out["p_value"] == pytest.approx(1 / 3)  # the exact test: no evidence at 2 vs 2
    assert out["test"] == "Mann-Whitney U"
    out = C.compare(_two_algos(2, 5.0), "v", "cppo", "ppo", ["Hopper-v5"], min_seeds=1)
    assert out["verdict_text"] == "undecided at 2 seeds"  # the rank test alone blocks it


def test_verdict_rule_keeps_false_verdicts_at_the_tests_level():
    """Two samples from one distribution: the bootstrap interval alone excludes 0.5 too often
    with 5 seeds; with the rank test required, at most ~5 % of verdicts are wrong."""
    rng = np.random.default_rng(0)
    trials, boot_only, rule = 300, 0, 0
    for t in range(trials):
        x, y = rng.normal(size=5), rng.normal(size=5)
        iv = S.probability_of_improvement_ci(x, y, n_boot=1000, seed=t)
        boot_only += S.verdict(iv.lo, iv.hi, 5) != "undecided"
        rule += S.verdict(iv.lo, iv.hi, 5, p_value=S.mann_whitney_p(x, y)) != "undecided"
    assert boot_only / trials > 0.07  # anti-conservative on its own
    assert rule / trials <= 0.06


def test_rank_tests():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=7), rng.normal(0.7, 1.0, size=7)
    # with one task the permutation test approximates the exact Mann-Whitney test
    assert S.stratified_permutation_p({"a": x}, {"a": y}, n_perm=20000) == pytest.approx(
        S.mann_whitney_p(x, y), abs=0.02
    )
    # two tasks, complete separation in both: of the C(6, 3)^2 = 400 relabellings only the
    # observed one and its mirror image are as extreme, p = 2/400 = 0.005 (10,000 draws: a
    # standard error of 0.0007)
    p = S.stratified_permutation_p(
        {"a": [5, 6, 7], "b": [9, 8, 7]}, {"a": [1, 2, 3], "b": [0, 1, 2]}
    )
    assert abs(p - 0.005) < 0.003


def _average_ranks(a: np.ndarray) -> np.ndarray:
    """1-based ranks, tied values sharing the mean of their positions (written out)."""
    order = np.argsort(a, kind="stable")
    ranks = np.empty(a.size)
    i = 0
    while i < a.size:
        j = i
        while j + 1 < a.size and a[order[j + 1]] == a[order[i]]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def brute_force_wilcoxon_p(d) -> float:
    """Exact two-sided signed-rank p by enumerating all 2^n sign assignments of the nonzero
    |d| (zeros dropped, ties averaged): the share of assignments whose positive-rank sum T is
    at least as far from its null mean sum(ranks) / 2 as the observed one."""
    d = np.asarray(d, dtype=float)
    d = d[d != 0]
    r = _average_ranks(np.abs(d))
    signs = np.array(list(itertools.product([0.0, 1.0], repeat=d.size)))  # (2^n, n)
    t = signs @ r
    mid = r.sum() / 2
    observed = abs(r[d > 0].sum() - mid)
    return float(np.mean(np.abs(t - mid) >= observed - 1e-9))


def brute_force_u(x, y) -> tuple[float, np.ndarray, float]:
    """U = #{x_i > y_j} + #{x_i = y_j} / 2 of the observed split, U of every choice of which n
    of the n + m pooled values are the x sample (by enumeration), and the null mean n m / 2."""
    z = np.concatenate([np.asarray(x, float), np.asarray(y, float)])
    n, total = len(x), z.size
    wins = (z[:, None] > z[None, :]) + 0.5 * (z[:, None] == z[None, :])

    def u(chosen) -> float:
        rest = [j for j in range(total) if j not in chosen]
        return float(wins[np.ix_(list(chosen), rest)].sum())

    us = np.array([u(c) for c in itertools.combinations(range(total), n)])
    return u(range(n)), us, n * (total - n) / 2


def brute_force_mann_whitney_p(x, y) -> float:
    """Exact two-sided p of U by enumeration (:func:`brute_force_u`)."""
    observed, us, mid = brute_force_u(x, y)
    return float(np.mean(np.abs(us - mid) >= abs(observed - mid) - 1e-9))


def test_wilcoxon_p_is_the_exact_signed_rank_p():
    # By hand: d = 1..5 all positive, T = 15, the largest of the 2^5 = 32 sign assignments;
    # only T = 15 and T = 0 are that far from the mean 7.5: p = 2/32.
    assert S.wilcoxon_p([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(2 / 32, rel=1e-12)
    assert brute_force_wilcoxon_p([1.0, 2.0, 3.0, 4.0, 5.0]) == 2 / 32
    # One sign flipped on the smallest: T = 14; T in {0, 1, 14, 15} are as extreme: 4/32.
    assert S.wilcoxon_p([-1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(4 / 32, rel=1e-12)
    assert S.wilcoxon_p(np.arange(1.0, 9.0)) == pytest.approx(2 / 256, rel=1e-12)  # 1..8
    assert S.wilcoxon_p([3.0]) == 1.0  # one value: T = 1 or 0, both as extreme
    rng = np.random.default_rng(5)
    for case in range(40):
        n = int(rng.integers(1, 13))
        d = rng.normal(0.5, 1.0, size=n)
        if case % 4 == 1:  # ties in |d| (scipy then runs its permutation test)
            d = np.round(d * 2) / 2
        if case % 4 == 2 and n > 1:  # zeros, which the test drops
            d[: n // 3] = 0.0
        if np.all(d == 0):
            continue
        assert S.wilcoxon_p(d) == pytest.approx(brute_force_wilcoxon_p(d), rel=1e-9), d
    assert S.wilcoxon_p([0.0, 0.0]) == 1.0 and math.isnan(S.wilcoxon_p([]))


def test_mann_whitney_p_is_the_exact_rank_sum_p_without_ties():
    # By hand: x = [1, 2] below y = [3, 4]: U = 0; of the C(4, 2) = 6 splits, U = 0 and U = 4
    # are as extreme: 2/6.
    assert S.mann_whitney_p([1, 2], [3, 4]) == pytest.approx(1 / 3, rel=1e-12)
    # x = [1, 4], y = [2, 3, 5]: U = 0 + 2 = 2, the null mean 3; over the C(5, 2) = 10 splits U
    # takes 0, 1, 2, 2, 3, 3, 4, 4, 5, 6: all but the two 3s are as far from 3: 8/10.
    assert S.mann_whitney_p([1, 4], [2, 3, 5]) == pytest.approx(0.8, rel=1e-12)
    assert brute_force_mann_whitney_p([1, 4], [2, 3, 5]) == 0.8
    # 5 against 5, completely separated: 2 / C(10, 5) = 2/252, the smallest p at 5 seeds.
    assert S.mann_whitney_p(np.arange(5.0) + 10, np.arange(5.0)) == pytest.approx(2 / 252)
    rng = np.random.default_rng(6)
    for _ in range(30):  # no ties, one sample of at most 8: scipy's exact distribution
        n, m = int(rng.integers(1, 8)), int(rng.integers(1, 9))
        x, y = rng.normal(0.8, 1.0, size=n), rng.normal(size=m)
        assert S.mann_whitney_p(x, y) == pytest.approx(
            brute_force_mann_whitney_p(x, y), rel=1e-9
        ), (x, y)
    assert S.mann_whitney_p([2, 2], [2]) == 1.0
    assert math.isnan(S.mann_whitney_p([], [1]))


def test_mann_whitney_p_with_ties_is_the_exact_permutation_p():
    # By hand: x = [1, 1], y = [2, 2]; of the C(4, 2) = 6 ways to pick x, {1, 1} gives U = 4 and
    # {2, 2} gives U = 0, the 4 mixed ones U = 2 = n m / 2: p = 2/6.
    assert S.mann_whitney_p([1, 1], [2, 2]) == pytest.approx(1 / 3, rel=1e-12)
    # Five 3s and one 4: wherever the 4 goes, |U - 4.5| = 0.5, so p = 1 (scipy's normal
    # approximation says 0.505).
    assert S.mann_whitney_p([3, 3, 3], [3, 4, 3]) == 1.0
    rng = np.random.default_rng(5)
    for _ in range(30):
        n, m = rng.integers(2, 6, size=2)
        x, y = rng.integers(0, 4, n).astype(float), rng.integers(0, 4, m).astype(float)
        if np.unique(np.concatenate([x, y])).size == 1:
            continue
        assert S.mann_whitney_p(x, y) == pytest.approx(brute_force_mann_whitney_p(x, y), abs=1e-12)


def test_stratified_permutation_p_against_every_relabelling():
    """Two tasks small enough to enumerate every relabelling within each: C(5, 2) x C(6, 3) =
    10 x 20 = 200. The Monte Carlo p (20,000 draws) must be within 4 standard errors of the
    exact share."""
    x = {"a": [3.0, 5.0], "b": [12.0, 15.0, 11.0]}
    y = {"a": [1.0, 2.0, 4.0], "b": [10.0, 13.0, 14.0]}
    # Observed: P_a = (2 + 3) / 6 = 5/6, P_b = (1 + 3 + 1) / 9 = 5/9, mean 25/36.
    assert S.probability_of_improvement(x, y) == pytest.approx(25 / 36)

    def per_task_p(xs, ys) -> list[float]:
        z = np.concatenate([xs, ys])
        out = []
        for chosen in itertools.combinations(range(z.size), len(xs)):
            rest = [j for j in range(z.size) if j not in chosen]
            a, b = z[list(chosen)], z[rest]
            out.append(float(np.mean((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :]))))
        return out

    pa, pb = per_task_p(x["a"], y["a"]), per_task_p(x["b"], y["b"])
    means = np.array([(p + q) / 2 for p in pa for q in pb])
    assert means.size == 200
    exact = float(np.mean(np.abs(means - 0.5) >= abs(25 / 36 - 0.5) - 1e-12))
    one_sided = float(np.mean(means >= 25 / 36 - 1e-12))
    se = math.sqrt(exact * (1 - exact) / 20_000)
    assert 0.05 < exact < 0.5 and abs(one_sided - exact) > 10 * se  # the check can tell them apart
    p = S.stratified_permutation_p(x, y, n_perm=20_000, seed=3)
    assert abs(p - exact) < 4 * se, (p, exact)


# -- loaders --------------------------------------------------------------------------------------
def test_results_path(results, tmp_path):
    assert R.results_path("x", results) == results
    (tmp_path / "results" / "p" / "runs").mkdir(parents=True)
    assert R.results_path("p", base=tmp_path) == tmp_path / "results" / "p"
    with pytest.raises(FileNotFoundError, match="paper-repro sweep --profile lite"):
        R.results_path("lite", base=tmp_path)
    assert R.profile_name(results, "other") == "synthetic"
    assert R.profile_name(tmp_path, "other") == "other"


def test_list_runs(results):
    runs = R.list_runs(results)
    assert len(runs) == 2 * 3 * 3 + 1
    assert runs["done"].sum() == 18
    unf = runs[~runs["done"]].iloc[0]
    assert (unf["algo"], unf["env_id"], unf["seed"]) == ("ppo", "Swimmer-v5", 9)
    assert math.isnan(unf["best_ret_mean"])
    assert set(runs["run_dir"]) >= {"runs/cppo/Hopper-v5/seed0"}
    # paper order: envs as in Table 1 (Swimmer before Hopper), algorithms VPG, PPO, CPPO
    assert list(dict.fromkeys(runs["env_id"])) == ["Swimmer-v5", "Hopper-v5"]
    assert list(dict.fromkeys(runs["algo"])) == ["vpg", "ppo", "cppo"]
    assert (runs["total_steps"] == 1000).all()
    sub = R.list_runs(results, envs=["Hopper-v5"], algos=["cppo"])
    assert len(sub) == 3 and set(sub["algo"]) == {"cppo"}
    with pytest.raises(ValueError, match="not in the results"):
        R.list_runs(results, envs=["Hopper-v3"])
    with pytest.raises(TypeError):
        R.list_runs(results, algos="cppo")


def test_compute_table_sums_wall_time_and_steps(tmp_path):
    # Three finished runs with known training times, one unfinished (not counted), and
    # evaluation times for two of the finished ones.
    runs = {  # (algo, seed): (train seconds, eval seconds or None)
        ("ppo", 0): (100.0, 30.0),
        ("ppo", 1): (300.0, None),
        ("cppo", 0): (200.0, 50.0),
    }
    jobs = []
    for (algo, seed), (train_s, eval_s) in [*runs.items(), (("cppo", 1), (999.0, None))]:
        rd = tmp_path / "runs" / algo / "Hopper-v5" / f"seed{seed}"
        rd.mkdir(parents=True)
        cfg = {"algo": algo, "env_id": "Hopper-v5", "seed": seed}
        (rd / "config.json").write_text(
            json.dumps({**cfg, "steps_per_epoch": 50, "total_steps": 100})
        )
        (rd / "progress.csv").write_text(
            f"epoch,total_steps,time\n0,50,{train_s / 3}\n1,100,{train_s}\n"
        )
        if (algo, seed) in runs:
            (rd / "done.json").write_text(json.dumps({"best_ret_mean": 1.0}))
        job = {"id": f"{algo}/Hopper-v5/seed{seed}", "run_dir": f"runs/{algo}/Hopper-v5/seed{seed}"}
        if eval_s is not None:
            job["eval_seconds"] = eval_s
        jobs.append(job)
    (tmp_path / "manifest.json").write_text(json.dumps({"profile": "x", "jobs": jobs}))

    t = R.compute_table(tmp_path).set_index("algo")
    assert list(t.columns) == [c for c in R.COMPUTE_COLUMNS if c != "algo"]
    assert t.loc["ppo", "runs"] == 2 and t.loc["cppo", "runs"] == 1
    assert t.loc["ppo", "steps"] == 200
    assert t.loc["ppo", "train_hours"] == pytest.approx(400.0 / 3600)
    assert t.loc["ppo", "eval_hours"] == pytest.approx(30.0 / 3600)  # the run without one: skipped
    assert t.loc["ppo", "sps_median"] == pytest.approx(np.median([100 / 100.0, 100 / 300.0]))
    assert t.loc["cppo", "train_hours"] == pytest.approx(200.0 / 3600)
    assert R.compute_table(tmp_path / "nothing").empty


def test_compute_table_charges_each_run_of_a_seed_group_its_share(tmp_path):
    # Two seeds trained in one process share one clock of 400 s; a third seed trained alone
    # for 300 s. The group's runs are each charged 200 s, as the sweep manifest charges them.
    for seed, (clock, sharing) in enumerate([(400.0, 2), (400.0, 2), (300.0, 1)]):
        rd = tmp_path / "runs" / "ppo" / "Hopper-v5" / f"seed{seed}"
        rd.mkdir(parents=True)
        cfg = {"algo": "ppo", "env_id": "Hopper-v5", "seed": seed}
        (rd / "config.json").write_text(
            json.dumps({**cfg, "steps_per_epoch": 50, "total_steps": 100})
        )
        (rd / "progress.csv").write_text(
            f"epoch,total_steps,time\n0,50,{clock / 2}\n1,100,{clock}\n"
        )
        (rd / "meta.json").write_text(json.dumps({"trainer": {"seeds_in_process": sharing}}))
        (rd / "done.json").write_text(json.dumps({"best_ret_mean": 1.0}))
    (tmp_path / "manifest.json").write_text(json.dumps({"profile": "x", "jobs": []}))
    t = R.compute_table(tmp_path).set_index("algo")
    assert t.loc["ppo", "train_hours"] == pytest.approx((200.0 + 200.0 + 300.0) / 3600)
    assert t.loc["ppo", "sps_median"] == pytest.approx(100 / 200.0)


def test_multiplier_diagnostics_flag_an_eta_outside_the_returns():
    rows = []
    for seed, etas in [(0, [5.0, 6.0, 7.0, 8.0]), (1, [5.0, -900.0, 7.0, 4000.0])]:
        for ep, eta in enumerate(etas):
            rows.append(
                {
                    "algo": "cppo",
                    "env_id": "Hopper-v5",
                    "seed": seed,
                    "epoch": ep,
                    "ret_min": 1.0,
                    "ret_max": 100.0,
                    "eta": eta,
                    "lam": 0.5 * 3**ep,
                }
            )
    rows.append({**rows[0], "algo": "cppo-code", "eta": -1e6})  # nu: not a quantile, not listed
    rows.append({**rows[0], "epoch": 4, "ret_min": np.nan, "ret_max": np.nan})  # no episode
    d = T.multiplier_diagnostics(pd.DataFrame(rows)).set_index("seed")
    assert list(d["algo"]) == ["cppo", "cppo"]
    assert d.loc[0, "eta_outside"] == 0.0 and d.loc[1, "eta_outside"] == 0.5
    # eta = -900 <= every return: that epoch's penalty is zero (eta = 4000 is outside, not off)
    assert d.loc[0, "penalty_off"] == 0.0 and d.loc[1, "penalty_off"] == 0.25
    assert d.loc[1, "eta_abs_max"] == 4000.0
    assert d.loc[0, "lam_first"] == 0.5 and d.loc[0, "lam_max"] == 0.5 * 27
    assert d.loc[0, "epochs"] == 5 and d.loc[0, "lam_final"] == 0.5  # the epoch-4 row's lambda
    assert T.multiplier_diagnostics(pd.DataFrame({"algo": ["ppo"]})).empty
    # Asked for as a nu algorithm, cppo-code gets its lambda and no eta statistics.
    nu = T.multiplier_diagnostics(pd.DataFrame(rows), nu_algos=["cppo-code"])
    code = nu[nu["algo"] == "cppo-code"].iloc[0]
    assert code["lam_first"] == 0.5 and code["epochs"] == 1
    assert np.isnan(code["eta_outside"]) and np.isnan(code["penalty_off"])
    assert np.isnan(code["eta_abs_max"])  # -1e6 is its nu, not an eta
    pd.testing.assert_frame_equal(  # the other runs as before
        nu[nu["algo"] == "cppo"].reset_index(drop=True),
        T.multiplier_diagnostics(pd.DataFrame(rows)).reset_index(drop=True),
    )


def test_departure_from_reference_finds_where_the_penalty_first_acts():
    def run(algo, seed, rets, etas):
        return [
            {
                "algo": algo,
                "env_id": "Hopper-v5",
                "seed": seed,
                "epoch": ep,
                "ret_mean": r,
                "ret_min": r - 10.0,
                "eta": e,
            }
            for ep, (r, e) in enumerate(zip(rets, etas, strict=True))
        ]

    ppo = [1.0, np.nan, 3.0, 4.0]  # epoch 1 had no complete episode
    rows = run("ppo", 0, ppo, [np.nan] * 4) + run("ppo", 1, ppo, [np.nan] * 4)
    # seed 0: eta below every return throughout, so the run is PPO's
    rows += run("cppo-tuned", 0, ppo, [-100.0] * 4)
    # seed 1: eta above the smallest return at epoch 2 (the penalty acts in that epoch's step),
    # so the returns differ from epoch 3; epoch 1's eta counts for nothing (no return)
    rows += run("cppo-tuned", 1, [1.0, np.nan, 3.0, 3.6], [-100.0, 1e9, 1e9, -100.0])
    rows += run("cppo-tuned", 7, ppo, [-100.0] * 4)  # no PPO run of seed 7: not listed
    d = T.departure_from_reference(pd.DataFrame(rows), final_fraction=0.5).set_index("seed")
    assert list(d.index) == [0, 1]
    assert bool(d.loc[0, "identical"]) and d.loc[0, "first_departure_epoch"] == -1
    assert d.loc[0, "penalty_epochs"] == 0 and d.loc[0, "first_penalty_epoch"] == -1
    assert not d.loc[1, "identical"]
    assert d.loc[1, "penalty_epochs"] == 1 and d.loc[1, "first_penalty_epoch"] == 2
    assert d.loc[1, "first_departure_epoch"] == 3
    assert d.loc[1, "final_ret"] == pytest.approx(3.3) and d.loc[1, "final_ret_reference"] == 3.5
    # a shorter run is not identical even if every common epoch matches
    short = [
        r for r in rows if not (r["algo"] == "cppo-tuned" and r["seed"] == 0 and r["epoch"] == 3)
    ]
    d = T.departure_from_reference(pd.DataFrame(short)).set_index("seed")
    assert d.loc[0, "first_departure_epoch"] == -1 and not d.loc[0, "identical"]
    assert T.departure_from_reference(pd.DataFrame({"algo": ["ppo"]})).empty


def _lagrangian_progress(etas_by_seed: dict[int, list[float]], algo: str = "cppo") -> pd.DataFrame:
    rows = []
    for seed, etas in etas_by_seed.items():
        for ep, eta in enumerate(etas):
            rows.append(
                {
                    "algo": algo,
                    "env_id": "Hopper-v5",
                    "seed": seed,
                    "epoch": ep,
                    "total_steps": 100 * (ep + 1),
                    "ret_min": 1.0,
                    "ret_max": 100.0,
                    "eta": eta,
                    "lam": (seed + 1) * 2.0**ep,
                }
            )
    return pd.DataFrame(rows)


def test_multiplier_curves_share_of_runs_with_eta_outside_and_lambda_spread():
    prog = _lagrangian_progress({0: [5.0, 500.0, 7.0, 8.0], 1: [-5.0, 6.0, 7.0, 9.0], 2: [5.0] * 4})
    c = T.multiplier_curves(prog, window=1).set_index("total_steps")
    assert list(c.columns) == [x for x in T.MULTIPLIER_CURVE_COLUMNS if x != "total_steps"]
    # epoch 0: seed 1 outside; epoch 1: seed 0 outside; epochs 2-3: none
    np.testing.assert_allclose(c["eta_outside"], [1 / 3, 1 / 3, 0.0, 0.0])
    np.testing.assert_allclose(c["lam_min"], [1.0, 2.0, 4.0, 8.0])
    np.testing.assert_allclose(c["lam_max"], [3.0, 6.0, 12.0, 24.0])
    np.testing.assert_allclose(c["lam_median"], [2.0, 4.0, 8.0, 16.0])
    assert (c["n"] == 3).all()
    # window 2: each run's share over its last two epochs, then the mean over runs
    w = T.multiplier_curves(prog, window=2).set_index("total_steps")["eta_outside"]
    np.testing.assert_allclose(w, [1 / 3, (0.5 + 0.5 + 0) / 3, (0.5 + 0 + 0) / 3, 0.0])
    # an epoch without a complete episode does not count as inside
    prog.loc[(prog["seed"] == 2) & (prog["epoch"] == 0), ["ret_min", "ret_max"]] = np.nan
    c = T.multiplier_curves(prog, window=1).set_index("total_steps")
    assert c.loc[100, "eta_outside"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="window"):
        T.multiplier_curves(prog, window=0)
    assert T.multiplier_curves(prog, algos=["pg-cmdp"]).empty
    # A nu algorithm's curves: its lambda spread, no eta escapes (its eta is not a quantile).
    code = T.multiplier_curves(prog.assign(algo="cppo-code"), algos=[], nu_algos=["cppo-code"])
    np.testing.assert_allclose(code["lam_median"], [2.0, 4.0, 8.0, 16.0])
    assert code["eta_outside"].isna().all()


def test_multiplier_summary_spreads_over_runs():
    prog = pd.concat(
        [
            _lagrangian_progress({0: [5.0, 500.0], 1: [5.0, 6.0], 2: [-7.0, 6.0]}),
            _lagrangian_progress({0: [5.0, 6.0]}, algo="pg-cmdp"),
        ]
    )
    s = T.multiplier_summary(T.multiplier_diagnostics(prog)).set_index("algo")
    assert list(s.index) == ["pg-cmdp", "cppo"]  # paper order
    assert s.loc["cppo", "runs"] == 3 and s.loc["pg-cmdp", "runs"] == 1
    assert s.loc["cppo", "lam_final_min"] == 2.0 and s.loc["cppo", "lam_final_max"] == 6.0
    assert s.loc["cppo", "lam_final_median"] == 4.0
    assert s.loc["cppo", "eta_outside_min"] == 0.0 and s.loc["cppo", "eta_outside_max"] == 0.5
    # eta = -7 (seed 2) is below every return; eta = 500 (seed 0) is above them: penalty on
    assert s.loc["cppo", "penalty_off_min"] == 0.0 and s.loc["cppo", "penalty_off_max"] == 0.5
    assert s.loc["cppo", "eta_abs_max"] == 500.0
    assert s.loc["pg-cmdp", "eta_outside_max"] == 0.0
    assert T.multiplier_summary(T.multiplier_diagnostics(pd.DataFrame())).empty


def test_load_progress_and_curves(results):
    prog = R.load_progress(results)
    assert len(prog) == 18 * 10 + 5
    assert prog.loc[prog["epoch"] == 0, "ret_mean"].isna().all()  # empty cells are NaN
    assert len(R.load_progress(results, finished_only=True)) == 180
    curves = T.training_curves(R.load_progress(results, algos=["cppo"], envs=["Hopper-v5"]))
    last = curves[curves["total_steps"] == 1000].iloc[0]
    per_seed = np.array([1200.0, 1210.0, 1220.0])
    assert last["mean"] == pytest.approx(per_seed.mean())
    assert last["std"] == pytest.approx(per_seed.std(ddof=1))
    assert last["n"] == 3
    assert curves[curves["total_steps"] == 100].iloc[0]["n"] == 0  # epoch 0: no episode
    sm = T.training_curves(R.load_progress(results, algos=["cppo"], envs=["Hopper-v5"]), smooth=2)
    r = sm[sm["total_steps"] == 1000].iloc[0]
    assert r["mean"] == pytest.approx((per_seed * (1.0 + 0.9) / 2).mean())


def test_load_best_and_table(results):
    best = R.load_best(results)
    assert len(best) == 18  # the unfinished run is left out
    row = best[(best["algo"] == "ppo") & (best["env_id"] == "Hopper-v5") & (best["seed"] == 1)]
    row = row.iloc[0]
    assert row["best_ret_mean"] == 1010.0
    assert row["best_epoch"] == 9
    assert row["final_ret"] == pytest.approx(1010.0)  # last 10 % of 10 epochs = the last one
    tab = T.best_return_table(best)
    c = tab[(tab["algo"] == "cppo") & (tab["env"] == "Swimmer")].iloc[0]
    assert (c["mean"], c["std"], c["n"]) == pytest.approx((160.0, 10.0, 3))
    marked = T.best_in_column(tab)
    assert set(marked.loc[marked["best"], "algo"]) == {"cppo"}
    comp = T.table1_comparison(tab)
    ours = comp[comp["source"] == "ours"].set_index("algo")
    assert ours.loc["cppo", "Hopper"] == "1210.0 ± 10.0" and ours.loc["cppo", "Hopper:best"]
    paper = comp[comp["source"] == "paper"].set_index("algo")
    assert paper.loc["cppo", "Hopper"] == "3144.6 ± 158.4"
    assert set(paper.index) == {"vpg", "trpo", "ppo", "pg-cmdp", "cppo"}
    assert "Ant" not in comp.columns  # the paper's rows are restricted to our envs
    md = T.markdown_table(
        pd.DataFrame({"a": ["x", "y"], "b": [1.5, np.nan]}),
        pd.DataFrame({"a": [True, False], "b": [False, False]}),
    )
    assert md.splitlines() == ["| a | b |", "|---|---|", "| **x** | 1.5 |", "| y |  |"]


def test_paper_table1_is_the_papers():
    t = T.paper_table1()
    assert len(t) == 25 and (t["n"] == 10).all()
    means = t.set_index(["algo", "env"])["mean"]
    # docs/sources.md, "Published numbers", order Ant / HalfCheetah / Hopper / Walker2d / Swimmer
    facts = {
        "vpg": (12.8, 896.9, 888.4, 628.6, 48.3),
        "trpo": (1625.4, 2073.8, 2391.4, 2005.6, 101.2),
        "ppo": (3372.2, 3245.4, 2726.0, 2946.3, 122.0),
        "pg-cmdp": (7.4, 928.7, 1039.2, 596.7, 55.4),
        "cppo": (3514.7, 3680.5, 3144.6, 3194.0, 182.5),
    }
    for algo, vals in facts.items():
        for env, v in zip(
            ("Ant", "HalfCheetah", "Hopper", "Walker2d", "Swimmer"), vals, strict=True
        ):
            assert means[(algo, env)] == v
    marked = T.best_in_column(t)
    assert set(marked.loc[marked["best"], "algo"]) == {"cppo"}  # bold in every column


def test_load_eval_and_risk(results):
    ev = R.load_eval(results, "mass")
    assert len(ev) == 18 * 3 and set(ev["level"]) == {0.5, 1.0, 2.0}
    assert R.load_eval(results, "uniform").empty  # no such table: empty, with the columns
    assert "ret_mean" in R.load_eval(results, "uniform").columns
    with pytest.raises(ValueError, match="policy 'best'"):
        R.load_eval(results, "mass", policy="best")
    assert len(R.load_eval(results, "mass", policy=None)) == 54
    risk = R.load_risk(results, algos=["vpg"])
    assert len(risk) == 6 and set(risk["algo"]) == {"vpg"}
    assert R.available_disturbances(results)[:3] == ["none", "mass", "noise"]


def test_disturbance_curves(results):
    c = T.disturbance_curves(R.load_eval(results, "mass", envs=["Hopper-v5"], algos=["ppo"]))
    assert list(c["level"]) == [0.5, 1.0, 2.0]
    at1 = c[c["level"] == 1.0].iloc[0]
    assert at1["mean"] == pytest.approx(1010.0) and at1["std"] == pytest.approx(10.0)
    assert at1["mass_paper"] == pytest.approx(3.53)  # k times the paper's Hopper torso mass
    assert at1["torso_mass"] == pytest.approx(3.6652)
    n = T.disturbance_curves(R.load_eval(results, "noise", envs=["Swimmer-v5"]))
    assert n["mass_paper"].isna().all() and n["torso_mass"].isna().all()


def test_robustness_table_drop_definitions(results):
    none = R.load_eval(results, "none")
    mass = R.load_eval(results, "mass", envs=["Hopper-v5"], algos=["ppo"])
    rob = T.robustness_table(mass, none)
    r = rob[rob["seed"] == 0].iloc[0]
    # k = 0.5 and 2 are both one octave away: each costs 30 % of 1000
    assert r["ret_undisturbed"] == 1000.0
    assert r["ret_disturbed"] == pytest.approx(700.0)
    assert r["drop"] == pytest.approx(300.0) and r["rel_drop"] == pytest.approx(0.3)
    assert r["n_levels"] == 2
    big = T.robustness_table(mass, none, how="largest").iloc[0]
    assert big["n_levels"] == 2 and big["drop"] == pytest.approx(300.0)  # a tie: both ends
    noise = R.load_eval(results, "noise", envs=["Hopper-v5"], algos=["cppo"])
    m = T.robustness_table(noise, none).iloc[0]
    assert m["drop"] == pytest.approx(1200.0 * 0.1 * (1 + 2) / 2)  # mean over eps 0.1, 0.2
    lg = T.robustness_table(noise, none, how="largest").iloc[0]
    assert lg["drop"] == pytest.approx(1200.0 * 0.1 * 2) and lg["level_max"] == 0.2
    # without the undisturbed level in the grid, the 'none' table is used
    no0 = T.robustness_table(noise[noise["level"] > 0], none).iloc[0]
    assert no0["ret_undisturbed"] == 1200.0 and no0["drop"] == pytest.approx(m["drop"])
    assert math.isnan(T.robustness_table(noise[noise["level"] > 0]).iloc[0]["drop"])
    with pytest.raises(ValueError, match="how"):
        T.robustness_table(noise, how="max")


def test_vfr_join_and_spearman(results):
    none = R.load_eval(results, "none")
    rob = T.robustness_table(R.load_eval(results, "fgsm"), none)
    j = T.vfr_vs_drop(R.load_risk(results), rob)
    assert len(j) == 18 and {"vfr_critic", "vfr_mc", "ret_cvar", "drop"} <= set(j.columns)
    rho = T.spearman_table(j, ["vfr_critic", "vfr_mc"], "drop")
    assert len(rho) == 4  # 2 envs x 1 disturbance x 2 variables
    for r in rho.itertuples():
        sub = j[j["env_id"] == r.env_id]
        expect = stats.spearmanr(sub[r.x], sub["drop"]).statistic
        assert r.rho == pytest.approx(expect) and r.n == 9
    # the synthetic drop is proportional to base * sensitivity, as is vfr_critic
    assert (rho.loc[rho["x"] == "vfr_critic", "rho"] > 0.9).all()
    tiny = T.spearman_table(j.head(2), ["vfr_critic"], "drop")
    assert tiny["rho"].isna().all()
    ranks = T.within_rank(j, "drop")
    assert ranks.between(0, 1).all() and ranks.max() == 1.0


def _robust(results: Path) -> pd.DataFrame:
    none = R.load_eval(results, "none")
    return pd.concat(
        [T.robustness_table(R.load_eval(results, d), none) for d in C.ROBUSTNESS_DISTURBANCES]
    )


def test_seeds_label_gives_the_range_when_tasks_differ():
    assert T.seeds_label([5, 5]) == "5 seeds"
    assert T.seeds_label([4, 5, 0]) == "4-5 seeds"  # 0: the task has no run of this algorithm
    assert T.seeds_label([1]) == "1 seed"
    assert T.seeds_label([0, 0]) == "0 seeds"


def test_claims_with_three_seeds_are_undecided(results):
    best = R.load_best(results)
    ret = C.return_claims(best, n_boot=500)
    # cppo beats ppo and vpg in every seed pair of every env, but 3 vs 3 seeds cannot show it
    assert set(ret["baseline"]) == {"vpg", "ppo"}
    assert set(ret["env"]) == {"Hopper-v5", "Swimmer-v5", "all"}
    assert (ret["poi"] == 1.0).all() and (ret["poi_lo"] == 1.0).all()
    per_env = ret[ret["env"] != "all"]
    assert (per_env["verdict_text"] == "undecided at 3 seeds").all()
    assert np.allclose(per_env["p_value"], 0.1)  # the exact test's smallest p
    # pooled over 2 tasks, 3 seeds each: complete separation in both is p ~ 2/400
    pooled = ret[ret["env"] == "all"]
    assert (pooled["p_value"] < 0.02).all() and (pooled["verdict"] == "holds").all()
    assert ret.loc[ret["env"] == "Swimmer-v5", "paper_emphasis"].all()
    assert not ret.loc[ret["env"] == "all", "paper_emphasis"].any()
    allc = pd.concat(
        [
            per_env,
            C.robustness_claims(_robust(results), n_boot=500),
            C.degradation_claims(_robust(results), n_boot=500),
        ],
        ignore_index=True,
    )
    pairwise = allc[allc["claim"] != "degrades"]
    assert set(pairwise["verdict"]) == {"undecided"}
    # degrades counts each of the 3 algorithms once (its IQM drop), not 3 x 3 runs as if they
    # were independent: 3 positive values give the exact Wilcoxon p = 2/8, so it is undecided.
    dg = allc[allc["claim"] == "degrades"]
    assert np.allclose(dg["p_value"], 2 / 8) and (dg["verdict"] == "undecided").all()
    md = C.claims_markdown(allc, "t")
    assert md.startswith("t\n\n| section |") and "undecided at 3 seeds" in md


def test_claims_with_six_seeds_hold(tmp_path):
    results = write_synthetic_results(tmp_path / "r", seeds=range(6), unfinished=None)
    best = R.load_best(results)
    ret = C.return_claims(best, n_boot=500)
    assert (ret["verdict"] == "holds").all()
    assert set(ret["test"]) == {"Mann-Whitney U", "permutation within tasks"}
    assert (ret["p_value"] < 0.01).all()
    # reversed roles: the claim that PPO beats CPPO does not hold
    rev = C.return_claims(best, targets=("ppo",), baselines=("cppo",), n_boot=500)
    assert (rev["verdict"] == "does not hold").all() and (rev["poi"] < 0.02).all()
    rob = _robust(results)
    rc = C.robustness_claims(rob, n_boot=500)
    assert set(rc["disturbance"]) == {"mass", "noise", "fgsm"}
    assert set(rc["metric"]) == {"ret_disturbed", "drop"}
    assert (rc["verdict"] == "holds").all()  # higher disturbed return and a smaller drop
    dg = C.degradation_claims(rob, n_boot=500)  # 3 algorithms, one value each: p >= 2/8
    assert len(dg) == 6 and (dg["verdict"] == "undecided").all() and (dg["iqm_target"] > 0).all()
    assert (dg["test"] == "Wilcoxon signed-rank over algorithms").all()
    assert (dg["n_target"] == 3).all()
    lv = C.low_vfr_claims(R.load_risk(results), rob, n_boot=500)
    assert set(lv["target"]) == {"vpg"} and set(lv["baseline"]) == {"ppo", "cppo"}
    assert (lv["poi"] > 0.5).all()
    # vfr_mc has seed-dependent overlap on Swimmer (P = 0.83, exact p = 0.065): undecided
    assert (lv.loc[lv["metric"] != "vfr_mc", "verdict"] == "holds").all()
    allc = pd.concat([ret, rc, dg, lv], ignore_index=True)
    assert list(allc.columns) == C.CLAIM_COLUMNS
    counts = C.verdict_counts(allc)
    assert counts["holds"] == (allc["verdict"] == "holds").sum() >= len(allc) - 2 - len(dg)
    ov = C.claims_overview(pd.concat([allc, rev], ignore_index=True))
    envs = R.sorted_envs(["Hopper-v5", "Swimmer-v5"])
    assert list(ov.columns) == [*C.CLAIM_OVERVIEW_KEYS, *envs, "all"]
    assert len(ov) == len(allc[allc["env"] != "all"]) // 2 + len(rev) // 3
    cppo_ppo = ov[(ov["claim"] == "return") & (ov["target"] == "cppo") & (ov["baseline"] == "ppo")]
    assert len(cppo_ppo) == 2 and cppo_ppo["all"].str.startswith("✓ ").all()
    ppo_cppo = ov[(ov["target"] == "ppo") & (ov["baseline"] == "cppo")]
    assert ppo_cppo[["Hopper-v5", "Swimmer-v5", "all"]].map(lambda c: c.startswith("✗")).all(None)
    # robustness rows have no pooled "all" comparison; degrades shows an IQM, not a P
    assert (ov.loc[ov["claim"] == "mass", "all"] == "").all()
    assert ov.loc[ov["claim"] == "degrades", "Hopper-v5"].str.match(r"\? IQM \d+").all()
    md = C.claims_overview_markdown(ov, "T")
    assert md.startswith(f"T\n\n| section | comparison | {' | '.join(envs)} | all |")
    assert "| 5.3 | mass: drop, cppo vs ppo |" in md
    assert "degrades (noise): drop, every algorithm" in md


# -- the notebooks --------------------------------------------------------------------------------
# The experiment notebooks' runs, by the name of their figures and executed copies (the four
# robustness figures are runs of one notebook, fig_robustness).
EXPERIMENT_NOTEBOOKS = [
    "fig1_training_curves",
    "table1_best_returns",
    "fig2_mass",
    "fig3_observation_noise",
    "fig4_fgsm",
    "fig5_strong_attacks",
    "fig6_vfr_vs_robustness",
    "claims",
    "multipliers",
    "compute",
]
NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
RUNS = {r.name: r for r in notebook_runs()}


@pytest.mark.parametrize("name", EXPERIMENT_NOTEBOOKS)
def test_experiment_notebook_is_clean_and_parameterised(name):
    from paper_repro.notebooks import declared_parameters

    run = RUNS[name]
    nb = json.loads(run.path.read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None
    assert {"figures_dir", "quick", "profile", "results_dir", "envs", "algos"} | set(
        run.parameters
    ) <= declared_parameters(run.path)
    first_code = next(c for c in nb["cells"] if c["cell_type"] == "code")
    assert "parameters" in first_code["metadata"].get("tags", [])


# The figures a notebook writes (most write one, under its own name).
FIGURES_OF = {
    "claims": ["claims_return", "claims_robustness", "claims_low_vfr"],
    "fig6_vfr_vs_robustness": ["fig6_vfr_vs_robustness", "fig6_scatter"],
}


def assert_no_overprinted_text(layout: Path, figure_names: list[str]) -> None:
    """Every figure's titles, suptitle, axis labels, legends and cell annotations (recorded by
    save_figure under PAPER_REPRO_LAYOUT_DIR) are pairwise disjoint."""
    from paper_repro.plotting import overlapping_texts

    for fig_name in figure_names:
        boxes = json.loads((layout / f"{fig_name}.json").read_text())
        assert boxes, f"{fig_name}: no text recorded"
        pairs = overlapping_texts(boxes)
        assert not pairs, f"{fig_name}: overprinted text: " + "; ".join(
            f"{a['kind']} {a['text'][:30]!r} / {b['kind']} {b['text'][:30]!r}" for a, b in pairs[:5]
        )


def test_legend_below_lists_each_label_once_under_the_panels_and_fits_the_width():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import algo_label, legend_below, overlapping_texts, text_boxes

    names = [f"algorithm number {k}, a long label" for k in range(8)]
    for width in (24.0, 6.0):
        fig, axes = plt.subplots(1, 2, figsize=(width, 3), squeeze=False)
        for j, ax in enumerate(axes.flat):
            for k, lab in enumerate(names[: 6 + 2 * j]):  # the second panel has two more
                ax.plot([0, 1], [k, k + j], label=lab)
            ax.axvline(0.5, label="_hidden")
            ax.set_title(f"panel {j}")
        legend = legend_below(fig, axes)
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        assert [t.get_text() for t in legend.get_texts()] == names
        box = legend.get_window_extent(renderer)
        assert box.width <= fig.bbox.width
        lowest = min(ax.get_tightbbox(renderer).y0 for ax in axes.flat)
        assert box.y1 <= lowest + 1.0  # under every panel, tick labels included
        assert not overlapping_texts(text_boxes(fig))
        ncol = legend._ncols
        plt.close(fig)
        assert (ncol == 8) if width == 24.0 else (ncol < 8)
    fig, ax = plt.subplots()
    assert legend_below(fig, ax) is None and not fig.legends
    for lab in ("training mass", algo_label("cppo"), algo_label("vpg")):
        ax.plot([0, 1], [0, 1], label=lab)
    got = [t.get_text() for t in legend_below(fig, ax).get_texts()]
    assert got == [algo_label("vpg"), algo_label("cppo"), "training mass"]  # palette order
    plt.close(fig)


def test_the_layout_check_sees_crowded_tick_labels_and_ignores_undrawn_ones():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import overlapping_texts, text_boxes

    def pairs(labels: list[str], ylim: tuple[float, float] = (0, 1)) -> list:
        fig, ax = plt.subplots(figsize=(3, 2))
        ax.bar(range(len(labels)), 1.0)
        ax.set_xticks(range(len(labels)), labels)
        ax.set_ylim(*ylim)
        ax.set_title("a title")
        out = overlapping_texts(text_boxes(fig))
        plt.close(fig)
        return [(a["kind"], b["kind"]) for a, b in out]

    crowded = pairs([f"algorithm number {k}, tuned" for k in range(4)])
    assert crowded and all(k == ("xtick", "xtick") for k in crowded)
    assert pairs(["a", "b", "c"]) == []
    assert pairs(["a", "b", "c"], ylim=(0, 0.999)) == []  # the tick at 1.0 is not drawn


@pytest.mark.parametrize("name", EXPERIMENT_NOTEBOOKS)
def test_experiment_notebook_runs_on_synthetic_results(name, results5, tmp_path, monkeypatch):
    """Every experiment notebook on five synthetic tasks: it writes its figures, tables and
    summary, and no two texts of a figure overlap."""
    from paper_repro.notebooks import run_notebook
    from paper_repro.plotting import LAYOUT_ENV

    results, run = results5, RUNS[name]
    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    figures = tmp_path / "figures"
    run_notebook(
        run.path,
        {"figures_dir": str(figures), "quick": True, "results_dir": str(results), **run.parameters},
        out_dir=tmp_path / "build",
        name=name,
    )
    assert (tmp_path / "build" / f"{name}.ipynb").is_file()
    for fig_name in FIGURES_OF.get(name, [name]):
        for ext in ("png", "pdf"):
            assert (figures / f"{fig_name}.{ext}").stat().st_size > 0, f"{fig_name}.{ext} missing"
    assert (figures / f"{name}.csv").stat().st_size > 0, f"{name}.csv missing"
    assert_no_overprinted_text(tmp_path / "layout", FIGURES_OF.get(name, [name]))
    summary = json.loads((figures / f"{name}_summary.json").read_text())
    assert summary["parameters"]["profile"] == "synthetic"
    if name == "claims":
        assert (figures / "claims.md").read_text().count("\n") > 10
        overview = (figures / "claims_overview.md").read_text()
        assert "| section | comparison |" in overview and "? " in overview
        table = pd.read_csv(figures / "claims.csv")
        assert list(table.columns) == [*C.CLAIM_COLUMNS, *C.CORRECTION_COLUMNS]
        # 3 seeds per task: no per-task verdict is possible (exact p >= 0.1)
        pairwise = table[(table["env"] != "all") & (table["claim"] != "degrades")]
        assert set(pairwise["verdict"]) == {"undecided"}
    if name == "compute":
        md = (figures / "compute.md").read_text()
        # 45 finished runs x 1000 steps (5 tasks x 3 algos x 3 seeds); 60 s of training each;
        # evaluation 30/90/120 s per run, 15 runs of each algorithm
        assert (
            "45 runs, 45,000 environment steps, 0.75 h of training and 1.00 h of evaluation" in md
        )
        assert "| Hopper-v5 | CPPO | 3 | 1 | 2 |" in md
        assert "| Swimmer-v5 | VPG | 3 | 1 | 0.5 |" in md
    if name == "multipliers":
        md = (figures / "multipliers.md").read_text()
        # 3 CPPO runs; lambda ends at 0.5 * 2^9 = 256 in all; seed 2's eta is outside in the 9
        # epochs that have returns (epoch 0 has none), the others' never
        assert "| CPPO | Hopper-v5 | 3 | 256 / 256 / 256 | 0-100% |" in md
        assert "| CPPO | Swimmer-v5 | 3 |" in md
        curves = pd.read_csv(figures / "multipliers.csv")
        last = curves[curves["total_steps"] == 1000]
        np.testing.assert_allclose(last["eta_outside"], 1 / 3)
    if name == "table1_best_returns":
        assert "**1210.0 ± 10.0**" in (figures / f"{name}.md").read_text()


def test_run_all_restricts_experiment_notebooks_to_the_given_tasks(results, tmp_path):
    from paper_repro.notebooks import run_all

    figures = tmp_path / "figures"
    run_all(
        profile="synthetic",
        figures_dir=figures,
        quick=True,
        only=["table1_best_returns"],
        results_dir=results,
        out_dir=tmp_path / "build",
        envs=["Hopper-v5"],
    )
    header = next(
        line
        for line in (figures / "table1_best_returns.md").read_text().splitlines()
        if "|" in line
    )
    assert "Hopper" in header and "Swimmer" not in header


@pytest.fixture(scope="module")
def ablation_results(tmp_path_factory) -> Path:
    return write_synthetic_results(
        tmp_path_factory.mktemp("results") / "ablation",
        algos=tuple(ABLATION_LABELS),
        seeds=(0, 1, 2, 3, 4),
        unfinished=None,
        config_of=ABLATION_LABELS,
    )


def test_ablation_claims_attribute_a_discount_effect_to_the_discount(ablation_results):
    best = R.load_best(ablation_results)
    none = R.load_eval(ablation_results, "none")
    ev = pd.concat([R.load_eval(ablation_results, d) for d in ("mass", "noise")])
    robust = T.robustness_table(ev, none)
    claims = C.ablation_claims(best, robust, disturbances=("mass", "noise"), n_boot=500)
    ret = claims[claims["metric"] == "ret_undisturbed"]
    discount = ret[ret["claim"] == "discount"]
    cvar = ret[ret["claim"] == "cvar_term"]
    # 5 seeds per group that separate completely: decided per task and pooled.
    assert set(discount["verdict"]) == {"holds"} and len(discount) == 2 * 3
    # Identical numbers at a matched gamma: P = 1/2, nothing decided.
    assert set(cvar["verdict"]) == {"undecided"} and (cvar["poi"] == 0.5).all()
    drop = claims[(claims["claim"] == "discount") & (claims["metric"] == "drop")]
    # The 0.999 configurations are less sensitive and score higher, so their drop is smaller
    # (better) though the drop is lower-is-better: P(smaller drop) = 1.
    assert set(drop["verdict"]) == {"holds"}
    runs = R.list_runs(ablation_results)
    summary = T.configuration_summary(robust, runs, ("mass", "noise"))
    hop = summary[(summary["env_id"] == "Hopper-v5") & (summary["measure"] == "return")]
    got = hop.set_index("algo")["mean"].to_dict()
    assert got == pytest.approx(
        {
            "ppo": 1020.0,
            "cppo-code-gamma0.99": 1020.0,
            "ppo-gamma0.999": 2020.0,
            "cppo-code": 2020.0,
        }
    )
    assert set(summary["gamma"]) == {0.99, 0.999}


def test_ablation_notebook_runs_on_synthetic_results(ablation_results, tmp_path, monkeypatch):
    from paper_repro.notebooks import run_notebook
    from paper_repro.plotting import LAYOUT_ENV

    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    figures = tmp_path / "figures"
    run_notebook(
        NOTEBOOK_DIR / "ablation_discount.ipynb",
        {"figures_dir": str(figures), "quick": True, "ablation_results_dir": str(ablation_results)},
        out_dir=tmp_path / "build",
    )
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"ablation_discount.{ext}").stat().st_size > 0
    summary = json.loads((figures / "ablation_discount_summary.json").read_text())
    verdicts = pd.DataFrame(summary["verdicts"])
    ret = verdicts[verdicts["metric"] == "ret_undisturbed"]
    assert set(ret[ret["claim"] == "discount"]["verdict"]) == {"holds"}
    assert set(ret[ret["claim"] == "cvar_term"]["verdict"]) == {"undecided"}
    assert_no_overprinted_text(tmp_path / "layout", ["ablation_discount"])


# -- the tuning rule of the sensitivity study ---------------------------------------------------
def test_selection_takes_the_highest_mean_and_breaks_ties_towards_the_default():
    from paper_repro.analysis import tuning

    cands = {
        "far": {"eta_rule": "quantile", "lambda_lr": 1e-5, "penalty_normalization": "step"},
        "near": {"eta_rule": "gradient", "eta_lr": 1.0, "lambda_lr": 1e-3},
        "default": {"eta_rule": "gradient", "eta_lr": 10.0, "lambda_lr": 1e-3},
        "low": {"eta_rule": "gradient", "eta_lr": 0.1, "lambda_lr": 1e-4},
    }
    assert tuning.distance_to_default(cands["default"]) == 0.0
    assert tuning.distance_to_default(cands["near"]) == pytest.approx(1.0)
    assert tuning.distance_to_default(cands["low"]) == pytest.approx(3.0)
    assert tuning.distance_to_default(cands["far"]) == pytest.approx(3.0 + 2.0 + 1.0)

    def frame(scores):
        return pd.DataFrame(
            [
                {"algo": a, "seed": s, "final_ret": v}
                for a, vs in scores.items()
                for s, v in enumerate(vs)
            ]
        )

    # A clear winner wins wherever it sits.
    pick = tuning.select_configuration(
        frame({"far": [900, 1100], "near": [500, 500], "default": [10, 20], "low": [0, 0]}), cands
    )
    assert pick["selected"] == "far" and pick["mean"] == 1000 and pick["runner_up"] == "near"
    # Equal means: the one closer to the default; equal distance too: by name.
    pick = tuning.select_configuration(
        frame({"far": [700, 700], "near": [600, 800], "default": [100, 100], "low": [700, 700]}),
        cands,
    )
    assert pick["selected"] == "near"
    ranked = tuning.rank_configurations(
        frame({"far": [1, 1], "near": [1, 1], "default": [1, 1], "low": [1, 1]}),
        cands,
    )
    assert list(ranked["algo"]) == ["default", "near", "low", "far"]
    with pytest.raises(ValueError, match="no finished run"):
        tuning.select_configuration(frame({"far": [1]}), cands)


@pytest.fixture(scope="module")
def sensitivity_results(tmp_path_factory) -> tuple[Path, str]:
    """The sensitivity profile's labels with made-up returns; one configuration is best."""
    from paper_repro.profiles import load_profile

    prof = load_profile("cppo-sensitivity")
    labels = list(prof.algos)
    winner = "cppo-etaq-lam1e-4-step"
    config_of = {}
    for i, lab in enumerate(labels):
        base = prof.base_algo(lab)
        config_of[lab] = {"algo": base}
        score = 3000.0 if lab == winner else 200.0 + 37.0 * i
        BASE.setdefault(lab, {"Hopper-v5": score, "Swimmer-v5": score})
        SENSITIVITY.setdefault(lab, 0.1)
        EVAL_SECONDS.setdefault(lab, 1.0)
    root = write_synthetic_results(
        tmp_path_factory.mktemp("results") / "sensitivity",
        algos=tuple(labels),
        envs=("Hopper-v5",),
        seeds=(100, 101),
        unfinished=None,
        config_of=config_of,
    )
    return root, winner


def test_sensitivity_notebook_selects_by_the_rule(sensitivity_results, tmp_path, monkeypatch):
    from paper_repro.notebooks import run_notebook
    from paper_repro.plotting import LAYOUT_ENV

    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    root, winner = sensitivity_results
    figures = tmp_path / "figures"
    run_notebook(
        NOTEBOOK_DIR / "cppo_sensitivity.ipynb",
        {
            "figures_dir": str(figures),
            "quick": True,
            "sensitivity_results_dir": str(root),
            "check_profile": "no-such-profile",
        },
        out_dir=tmp_path / "build",
    )
    summary = json.loads((figures / "cppo_sensitivity_summary.json").read_text())
    assert summary["selection"]["selected"] == winner
    assert len(summary["ranked"]) == 24 and summary["check"] is None
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"cppo_sensitivity.{ext}").stat().st_size > 0
    assert_no_overprinted_text(tmp_path / "layout", ["cppo_sensitivity"])


# -- many questions: Holm, families, calibration ---------------------------------------------
def test_holm_adjusted_p_values_match_a_hand_computed_example():
    # m = 4 finite p-values sorted: 0.005, 0.01, 0.03, 0.04. Holm multiplies them by 4, 3, 2, 1
    # -> 0.02, 0.03, 0.06, 0.04, then takes the running maximum -> 0.02, 0.03, 0.06, 0.06.
    got = S.holm_adjust([0.01, 0.04, 0.03, np.nan, 0.005])
    np.testing.assert_allclose(got, [0.03, 0.06, 0.06, np.nan, 0.02], rtol=1e-12)
    # A single question is not corrected; p-values are capped at 1.
    assert S.holm_adjust([0.02]).tolist() == [0.02]
    assert S.holm_adjust([0.6, 0.7]).tolist() == [1.0, 1.0]
    # Property: Holm rejects at 0.05 exactly the rows its step-down procedure rejects.
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = rng.uniform(0, 0.1, rng.integers(1, 12))
        order = np.argsort(p)
        reject = np.zeros(p.size, bool)
        for i, j in enumerate(order):
            if p[j] > 0.05 / (p.size - i):
                break
            reject[j] = True
        assert ((S.holm_adjust(p) < 0.05) == reject).all()


def test_corrected_verdicts_make_a_raw_finding_suggestive():
    assert S.corrected_verdict("holds", 0.01) == "holds"
    assert S.corrected_verdict("holds", 0.2) == "suggestive: holds"
    assert S.corrected_verdict("does not hold", 0.06) == "suggestive: does not hold"
    assert S.corrected_verdict("undecided", 0.001) == "undecided"
    assert S.corrected_verdict("holds", float("nan")) == "suggestive: holds"


def _claim(claim, env, target, baseline, p, verdict):
    row = dict.fromkeys(C.CLAIM_COLUMNS, math.nan)
    row.update(claim=claim, env=env, target=target, baseline=baseline, p_value=p,
               verdict=verdict, n_target=5, n_baseline=5, metric="m")  # fmt: skip
    return row


def test_correct_claims_adjusts_within_each_family_only():
    rows = [
        # family "return: cppo vs ppo", 6 rows: 2/252 is the best 5-vs-5 p; x6 = 0.048
        *[_claim("return", f"E{i}", "cppo", "ppo", 2 / 252, "holds") for i in range(6)],
        # family "return: cppo vs trpo", 7 rows: 7 x 2/252 = 0.056 > 0.05 -> suggestive
        *[_claim("return", f"E{i}", "cppo", "trpo", 2 / 252, "holds") for i in range(7)],
        # one row alone in its family is not corrected
        _claim("mass", "E0", "cppo", "ppo", 0.03, "does not hold"),
    ]
    out = C.correct_claims(pd.DataFrame(rows))
    fams = out.groupby("family")["family_rows"].first().to_dict()
    assert fams == {"return: cppo vs ppo": 6, "return: cppo vs trpo": 7, "mass: cppo vs ppo": 1}
    assert (out["verdict_corrected"].iloc[:6] == "holds").all()
    assert (out["verdict_corrected"].iloc[6:13] == "suggestive: holds").all()
    assert out["verdict_corrected"].iloc[13] == "does not hold"
    assert (out["verdict"].iloc[6:13] == "holds").all()  # the raw verdict is kept
    table = C.family_table(out)
    assert table.set_index("family").loc["return: cppo vs trpo", "decided_corrected"] == 0
    assert table.set_index("family").loc["return: cppo vs trpo", "decided_raw"] == 7
    # Both mass modes are one claim: their rows share a family.
    assert C.claim_family("mass", "cppo", "ppo") == "mass: cppo vs ppo"


def test_an_undecided_row_counts_seeds_only_where_it_compares_two_cells():
    two = _claim("return", "E0", "cppo", "ppo", 0.4, "undecided")
    one = {**_claim("degrades", "E0", "every algorithm", math.nan, 0.3, "undecided"),
           "n_target": 8, "n_baseline": 0}  # one value per algorithm  # fmt: skip
    out = C.correct_claims(pd.DataFrame([two, one]))
    assert list(out["verdict_text"]) == ["undecided at 5 seeds", "undecided at n = 8"]


@pytest.fixture(scope="module")
def lite_best():
    path = Path(__file__).resolve().parent.parent / "results" / "lite"
    if not (path / "runs").is_dir():
        pytest.skip("results/lite is not in this checkout")
    return R.load_best(path)


def test_the_correction_holds_the_family_wise_level_on_the_lite_runs_spread(lite_best):
    """Pairs of identical algorithms drawn from the lite runs' own spread, in families of 12
    rows (the size of a return family): the raw rule decides some row in about a third of the
    families; with Holm, at most 5 % (plus simulation noise)."""
    cal = C.calibrate_verdict_rule(lite_best, 12, seeds=(5, 10), n_families=120, n_boot=400)
    se = math.sqrt(0.05 * 0.95 / 120)
    for r in cal.itertuples():
        assert r.per_row <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / (120 * 12)), r
        assert r.per_family_raw > 0.15, r  # uncorrected: far above 5 % per family
        assert r.per_family_holm <= 0.05 + 2 * se, r


def test_identical_runs_are_found_and_the_first_algorithm_keeps_its_run():
    def run(algo, seed, rets, env="E-v0"):
        return pd.DataFrame({"algo": algo, "env_id": env, "seed": seed, "run_dir": f"{algo}/{seed}",
                             "epoch": range(len(rets)), "ret_mean": rets, "kl": 0.01})  # fmt: skip

    prog = pd.concat(
        [
            run("cppo-tuned", 0, [1.0, 2.0, np.nan]),  # PPO's seed 0, epoch for epoch
            run("ppo", 0, [1.0, 2.0, np.nan]),
            run("ppo", 1, [1.0, 2.5, 3.0]),
            run("cppo-tuned", 1, [1.0, 2.5, 3.5]),  # leaves PPO's run at the last epoch
            run("vpg", 0, [1.0, 2.0, np.nan], env="F-v0"),  # another task
        ]
    )
    dup = T.identical_runs(prog)
    assert dup[["run_dir", "same_as"]].to_dict("records") == [
        {"run_dir": "cppo-tuned/0", "same_as": "ppo/0"}
    ]


def test_identical_runs_of_lite_are_cppo_tuneds_five_ppo_runs():
    path = Path(__file__).resolve().parent.parent / "results" / "lite"
    if not (path / "runs").is_dir():
        pytest.skip("results/lite is not in this checkout")
    dup = T.identical_runs(R.load_progress(path))
    assert set(dup["algo"]) == {"cppo-tuned"} and len(dup) == 5
    assert all(
        s.replace("cppo-tuned", "ppo") == s2
        for s, s2 in zip(dup["run_dir"], dup["same_as"], strict=True)
    )


def test_exact_spearman_p_by_hand_and_over_algorithms():
    # 3 points in the same order: of the 3! = 6 orders, the identity and its reverse give
    # |rho| = 1: p = 2/6. With 4 points, 2/24.
    assert T.exact_spearman_p(np.array([1, 2, 3]), np.array([10, 20, 30])) == pytest.approx(1 / 3)
    assert T.exact_spearman_p(np.arange(4.0), np.arange(4.0) ** 2) == pytest.approx(1 / 12)
    # A constant has no order to test: p = 1, not the 0 that 0/0 compared as "nothing at least
    # as strong" once gave.
    assert T.exact_spearman_p(np.arange(4.0), np.ones(4)) == 1.0
    # Over algorithms: 3 algorithms x 4 runs each; the runs of an algorithm share its level, so
    # 12 runs look like strong evidence (scipy over runs: p < 0.001), 3 algorithms cannot be
    # (p = 1/3 at best).
    rng = np.random.default_rng(0)
    df = pd.DataFrame(
        {
            "env_id": "E",
            "disturbance": "noise",
            "algo": np.repeat(["a", "b", "c"], 4),
            "vfr": np.repeat([1.0, 2.0, 3.0], 4) + rng.normal(0, 0.01, 12),
            "drop": np.repeat([5.0, 6.0, 9.0], 4) + rng.normal(0, 0.01, 12),
            "gamma": [0.99] * 8 + [0.999] * 4,
        }
    )
    over_runs = stats.spearmanr(df["vfr"], df["drop"]).pvalue
    got = T.cluster_spearman_table(df, ["vfr"], "drop")
    assert over_runs < 1e-3 and got["p"].iloc[0] == pytest.approx(1 / 3) and got["n"].iloc[0] == 3
    # The critic's VFR only from runs trained at gamma 0.99: 2 algorithms left, no rho.
    only = T.cluster_spearman_table(df, ["vfr"], "drop", gamma_only={"vfr": 0.99})
    assert only["n"].iloc[0] == 2 and math.isnan(only["rho"].iloc[0])


def test_degrades_counts_each_algorithm_once():
    def robust(algo, drops, env="E-v0"):
        return pd.DataFrame({"algo": algo, "env_id": env, "seed": range(len(drops)),
                             "run_dir": [f"{algo}/{i}" for i in range(len(drops))],
                             "disturbance": "noise", "drop": drops})  # fmt: skip

    df = pd.concat([robust(a, [5.0 + i, 6.0, 7.0, 8.0, 9.0]) for i, a in enumerate("abcde")])
    out = C.degradation_claims(df, disturbances=["noise"], n_boot=500)
    # 5 algorithms, each one value: the exact Wilcoxon p of 5 positive values is 2/32.
    assert out["n_target"].iloc[0] == 5 and out["p_value"].iloc[0] == pytest.approx(2 / 32)
    dup = ["e/0", "e/1", "e/2", "e/3", "e/4"]
    out = C.degradation_claims(df, disturbances=["noise"], n_boot=500, exclude_runs=dup)
    assert out["n_target"].iloc[0] == 4 and out["p_value"].iloc[0] == pytest.approx(2 / 16)


def test_the_paper_hopper_plan_is_the_one_its_profile_pre_registered():
    import re

    from paper_repro.profiles import load_plan

    header = (Path(__file__).resolve().parent.parent / "profiles" / "paper-hopper.toml").read_text()
    declared = {m[0]: int(m[1]) for m in re.findall(r"#\s+(S\d) [^(]*\((\d+) rows\)", header)}
    plan = load_plan("paper-hopper")  # its plan file, profiles/plans/paper-hopper.toml
    registered = [r for r in plan.rows if r.family not in plan.exploratory]
    counts = pd.Series([r.family[:2] for r in registered]).value_counts().to_dict()
    assert declared == {k: v for k, v in counts.items() if k != "pr"} and counts["pr"] == 1
    first = registered[0]
    assert (first.family, first.target, first.baseline) == (
        "primary",
        "cppo-code",
        "ppo-gamma0.999",
    )
    assert (first.disturbance, first.metric, first.higher_is_better) == ("none", "final_ret", True)
    # The exploratory families say so in their names, and come after every registered row.
    assert plan.exploratory and all("exploratory" in f for f in plan.exploratory)
    assert plan.rows[: len(registered)] == tuple(registered)
    # The disturbances the header lists for S2 are the ones the plan reads.
    assert plan.disturbances == ("mass", "mass-authors", "noise", "fgsm", "critic", "mad")
    assert "under each of mass, mass-authors, noise, fgsm, critic, mad" in " ".join(header.split())
    assert (
        "PRIMARY ENDPOINT (a single test, no correction): the CVaR term at a matched discount,\n# cppo-code vs ppo-gamma0.999, on final return"
        in header
    )


def test_paper_hopper_claims_on_a_made_up_grid():
    rng = np.random.default_rng(3)
    algos = ["cppo-code", "ppo-gamma0.999", "ppo", "cppo-code-gamma0.99", "trpo", "cppo-code-bug"]
    best = pd.DataFrame(
        [
            {
                "algo": a,
                "env_id": "Hopper-v5",
                "seed": s,
                "run_dir": f"{a}/{s}",
                "best_ret_mean": 3000 + 100 * rng.normal(),
                "final_ret": 2500 + 100 * rng.normal() + (1000 if a == "cppo-code" else 0),
            }  # fmt: skip
            for a in algos
            for s in range(10)
        ]
    )
    from paper_repro.analysis.planned import planned_claims
    from paper_repro.profiles import load_plan

    frames = {"best": best, "robust": pd.DataFrame(columns=["disturbance"])}
    out = planned_claims(load_plan("paper-hopper"), frames, n_boot=500)
    primary = out[out["family"] == "primary"].iloc[0]
    # 10 vs 10 separated completely: exact Mann-Whitney p = 2 / C(20, 10); uncorrected.
    assert primary["p_value"] == pytest.approx(2 / math.comb(20, 10))
    assert primary["p_holm"] == primary["p_value"] and primary["verdict_corrected"] == "holds"
    assert set(out["family"]) == {
        "primary",
        "S1 return",
        "S4 the discount",
        "S5 what the bug does",
        "S6 the paper's numbers",
        # the exploratory families with runs (E1 needs best_ret_smooth, which this frame lacks)
        "E2 the leads over ppo on final return (exploratory)",
        "E3 who matches the paper's numbers (exploratory)",
    }  # fmt: skip (no disturbance rows yet)
    # Welch's t by hand: ours mean m1, sd s1, n1 = 10 against the paper's CPPO 3144.6 +- 158.4.
    w = out[out["baseline"] == "paper:cppo"].iloc[0]
    x = best.loc[best["algo"] == "cppo-code-bug", "best_ret_mean"].to_numpy()
    v1, v2 = x.var(ddof=1) / 10, 158.4**2 / 10
    t = (x.mean() - 3144.6) / math.sqrt(v1 + v2)
    dof = (v1 + v2) ** 2 / (v1**2 / 9 + v2**2 / 9)
    assert w["p_value"] == pytest.approx(2 * stats.t.sf(abs(t), dof), rel=1e-9)
    assert w["verdict"] == "does not hold"  # our made-up mean 3000 is far below 3144.6 +- 50


def test_a_partial_study_is_analysed_on_the_seeds_complete_in_every_cell():
    from paper_repro.profiles import load_profile

    cells = list(load_profile("paper-hopper").plan.cells)
    # The six cells are the profile's own (any order), nothing more.
    assert sorted(cells) == sorted(load_profile("paper-hopper").algos)
    # Seeds 0-2 everywhere; seed 3 only in the first two cells; trpo's seed 2 is trained but
    # not evaluated yet; a Walker2d run of seed 2 does not count for Hopper.
    best = pd.DataFrame(
        [{"algo": a, "env_id": "Hopper-v5", "seed": s} for a in cells for s in range(3)]
        + [{"algo": a, "env_id": "Hopper-v5", "seed": 3} for a in cells[:2]]
    )
    none = best[~((best["algo"] == "trpo") & (best["seed"] == 2))]
    assert C.complete_seeds(best, best, cells) == [0, 1, 2]
    assert C.complete_seeds(best, none, cells) == [0, 1]
    walker = none.assign(env_id="Walker2d-v5")
    assert C.complete_seeds(best, walker, cells) == []
    assert C.complete_seeds(best, pd.DataFrame(), cells) == []


def test_the_study_names_what_it_does_to_each_lite_verdict_and_its_decided_rows():
    key = ["target", "baseline", "disturbance", "metric"]
    cases = [  # family, the row's key, the study's verdict, lite's verdict on Hopper
        ("S1 return", "cppo-code", "ppo", "none", "final_ret", "holds", "holds"),
        ("S1 return", "cppo-code", "trpo", "none", "final_ret", "does not hold", "holds"),
        ("S3", "cppo-code", "ppo", "mass", "drop", "holds", "undecided"),
        ("S3", "cppo-code", "ppo", "noise", "drop", "undecided", "does not hold"),
        ("S3", "cppo-code", "ppo", "fgsm", "drop", "undecided", "suggestive: holds"),
        ("S6", "cppo-code-bug", "paper:cppo", "none", "best_ret_mean", "undecided", None),
    ]
    study = pd.DataFrame(
        [
            {**dict(zip(key, c[1:5], strict=True)), "family": c[0], "verdict_corrected": c[5]}
            for c in cases
        ]
    )
    # Lite's rows, and one Walker2d row of the same comparison that does not count for Hopper.
    lite = pd.DataFrame(
        [
            {**dict(zip(key, c[1:5], strict=True)), "env": "Hopper-v5", "verdict_corrected": c[6]}
            for c in cases
            if c[6]
        ]
        + [
            {
                **dict(zip(key, cases[4][1:5], strict=True)),
                "env": "Walker2d-v5",
                "verdict_corrected": "holds",
            }
        ]
    )
    compared = C.compare_with_lite(study, lite)
    assert list(compared["outcome"]) == [
        "confirms",
        "overturns",
        "decides",
        "no longer decided",
        "leaves undecided",
    ]  # fmt: skip (the paper's-number row has no lite counterpart)
    named = C.lite_outcome_rows(compared)
    assert named["overturns"] == [
        "cppo-code vs trpo: final return (lite: holds, now: does not hold)"
    ]
    assert named["leaves undecided"] == [
        "cppo-code vs ppo: drop under fgsm (lite: suggestive: holds, now: undecided)"
    ]
    # One string per comparison, its rows in order; two plain "undecided" verdicts go unsaid.
    both = C.lite_outcome_rows(compared.assign(outcome="leaves undecided", verdict="undecided"))
    assert both["leaves undecided"] == [
        "cppo-code vs ppo: final return (lite: holds, now: undecided), drop under mass, drop "
        "under noise (lite: does not hold, now: undecided), drop under fgsm (lite: suggestive: "
        "holds, now: undecided)",
        "cppo-code vs trpo: final return (lite: holds, now: undecided)",
    ]
    assert C.decided_rows(study) == {
        "S1 return": [
            "cppo-code vs ppo, final return: holds",
            "cppo-code vs trpo, final return: does not hold",
        ],
        "S3": ["cppo-code vs ppo, drop under mass: holds"],
        "S6": [],
    }
    assert C.row_label("ppo", "paper:ppo", "none", "best_ret_mean") == (
        "ppo vs the paper's ppo, best-policy return"
    )


def test_lite_verdicts_hold_the_claims_and_the_discount_ablation_rows(tmp_path):
    figures = Path(__file__).resolve().parents[1] / "figures"
    lite = C.lite_verdicts(figures)
    hopper = lite[lite["env"] == "Hopper-v5"]
    # The ablation's cells (only its rows have them) and the claims' cells are both there.
    assert {"ppo-gamma0.999", "cppo-code-gamma0.99"} <= set(hopper["target"])
    assert {"cppo-code", "vpg"} <= set(hopper["target"])
    assert hopper["verdict_corrected"].notna().all()
    # So every S4 discount row of the study (planned on the ablation's pairs) has a lite row.
    from paper_repro.profiles import load_plan

    plan = pd.DataFrame([r.__dict__ for r in load_plan("paper-hopper").rows])
    s4 = plan[plan["family"] == "S4 the discount"]
    keys = set(map(tuple, hopper[["target", "baseline", "disturbance", "metric"]].to_numpy()))
    assert set(map(tuple, s4[["target", "baseline", "disturbance", "metric"]].to_numpy())) <= keys
    with pytest.raises(FileNotFoundError, match="ablation_discount_summary.json"):
        (tmp_path / "claims.csv").write_text((figures / "claims.csv").read_text())
        C.lite_verdicts(tmp_path)


def test_family_numbers_spell_out_every_row_of_a_family_with_its_own_numbers():
    rows = pd.DataFrame(
        [
            ("S5", "bug", "fixed", "none", "final_ret", 2827.4, 2969.6, 0.12, 0.0556, "undecided"),
            ("S5", "bug", "fixed", "mass", "drop", 1538.9, 1684.9, 0.56, 0.84, "holds"),
            ("S6", "bug", "paper:cppo", "none", "best_ret_mean", 3222.2, 3144.6, np.nan, 0.248,
             "undecided"),
            ("S1", "a", "b", "none", "final_ret", 1.0, 2.0, 0.5, 1.0, "undecided"),
        ],
        columns=["family", "target", "baseline", "disturbance", "metric", "iqm_target",
                 "iqm_baseline", "poi", "p_value", "verdict_corrected"],
    )  # fmt: skip
    assert C.family_numbers(rows, "S5") == [
        "bug vs fixed, final return: IQM 2827 against 2970, P(better) = 0.12, p = 0.056; undecided",
        "bug vs fixed, drop under mass: IQM 1539 against 1685, P(better) = 0.56, p = 0.84; holds",
    ]
    assert C.family_numbers(rows, "S6") == [
        "bug vs the paper's cppo, best-policy return: mean 3222 against 3145, Welch p = 0.25; "
        "undecided"
    ]
    assert C.family_numbers(rows, "S2") == []


def test_interval_figure_stacks_each_familys_rows_with_their_intervals_and_no_text_overlaps():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import (
        UNDECIDED_COLOUR,
        VERDICT_COLOUR,
        interval_figure,
        overlapping_texts,
        text_boxes,
    )

    rng = np.random.default_rng(0)
    verdicts = ["holds", "does not hold", "suggestive: holds", "undecided"]
    rows = []
    for f, n in (("a family with a long name, matched discount", 7), ("S2", 1), ("S3", 12)):
        for k in range(n):
            p = float(rng.uniform())
            rows.append({"panel": f, "row": f"target-{k} vs a baseline: disturbed return (mass)",
                         "col": "Hopper-v5", "poi": p, "poi_lo": p / 2, "poi_hi": (1 + p) / 2,
                         "verdict": verdicts[k % 4], "emphasis": False})  # fmt: skip
    rows[3]["poi"] = float("nan")  # a row against a published number has no P
    cells = pd.DataFrame(rows)
    fig = interval_figure(cells, "a title", "a caption")
    panels = [ax for ax in fig.axes if ax.get_title(loc="left")]
    assert [ax.get_title(loc="left") for ax in panels] == list(dict.fromkeys(cells["panel"]))
    for ax, (_, sub) in zip(panels, cells.groupby("panel", sort=False), strict=True):
        assert [t.get_text() for t in ax.get_yticklabels()] == list(sub["row"])
        points = [line for line in ax.get_lines() if line.get_marker() == "o"]
        finite = sub[np.isfinite(sub["poi"])]
        assert len(points) == len(finite)  # one marker per comparison with a P
        for line, r in zip(points, finite.itertuples(), strict=True):
            assert line.get_xdata()[0] == pytest.approx(r.poi)
            assert line.get_color() == VERDICT_COLOUR.get(r.verdict, UNDECIDED_COLOUR)
        assert ax.get_xlim()[0] < 0 and ax.get_xlim()[1] > 1  # P = 0 or 1 not cut off
    assert not overlapping_texts(text_boxes(fig))
    plt.close(fig)


def test_the_paper_hopper_notebook_on_the_shipped_results_writes_legible_figures(
    tmp_path, monkeypatch
):
    """The study's notebook on the committed runs: its claims table (not the figure's data)
    under its own name, the summary the Results section is made from, no overprinted text."""
    from paper_repro.frontdoor import STUDY_FIGURES, study_block
    from paper_repro.notebooks import run_notebook
    from paper_repro.plotting import LAYOUT_ENV

    repo = Path(__file__).resolve().parents[1]
    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    figures = tmp_path / STUDY_FIGURES
    run_notebook(
        NOTEBOOK_DIR / "paper_hopper.ipynb",
        {"figures_dir": str(figures), "quick": True, "results_dir": str(repo / "results" / "paper-hopper"),
         "lite_figures_dir": str(repo / "figures"),
         "lite_results_dirs": [str(repo / "results" / d) for d in ("lite", "ablation-discount")]},
        out_dir=tmp_path / "build",
    )  # fmt: skip
    assert_no_overprinted_text(tmp_path / "layout", ["paper_hopper"])
    # The discount ablation's figure on this study's one task (its synthetic test has two).
    run_notebook(
        NOTEBOOK_DIR / "ablation_discount.ipynb",
        {"figures_dir": str(figures), "quick": True, "ablation_profile": "paper-hopper",
         "ablation_results_dir": str(repo / "results" / "paper-hopper")},
        out_dir=tmp_path / "build",
    )  # fmt: skip
    assert_no_overprinted_text(tmp_path / "layout", ["ablation_discount"])
    claims = pd.read_csv(figures / "paper_hopper_claims.csv")
    assert {"family", "p_holm", "verdict_corrected"} <= set(claims.columns)
    from paper_repro.profiles import load_plan

    assert set(claims["family"]) == set(load_plan("paper-hopper").families)
    block = study_block(tmp_path)
    assert "- S5 what the bug does:" in block and "  - cppo-code-bug vs cppo-code" in block


def test_keep_complete_seeds_keeps_like_with_like_task_by_task():
    cells = ["a", "b"]
    # Hopper: seeds 0-1 in both cells, seed 2 only in "a"; Swimmer: seed 0 in both, seed 1 of
    # "b" trained but not evaluated.
    best = pd.DataFrame(
        [("a", "Hopper-v5", s) for s in range(3)] + [("b", "Hopper-v5", s) for s in range(2)]
        + [(c, "Swimmer-v5", s) for c in cells for s in range(2)],
        columns=["algo", "env_id", "seed"],
    )  # fmt: skip
    none = best[~((best["algo"] == "b") & (best["env_id"] == "Swimmer-v5") & (best["seed"] == 1))]
    rows = best.assign(x=range(len(best)))
    kept = C.keep_complete_seeds(rows, best, none, cells)
    assert sorted(set(zip(kept["env_id"], kept["seed"], strict=True))) == [
        ("Hopper-v5", 0), ("Hopper-v5", 1), ("Swimmer-v5", 0),
    ]  # fmt: skip
    assert len(kept) == 6  # both cells of each kept (task, seed); other columns untouched
    assert C.keep_complete_seeds(rows, best, best.iloc[0:0], cells).empty
    assert C.keep_complete_seeds(rows, best, best, cells).equals(
        rows[~((rows["env_id"] == "Hopper-v5") & (rows["seed"] == 2))]
    )


def test_panel_figure_leaves_a_one_task_panel_room_under_a_long_legend():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import algo_label, legend_below, panel_figure

    algos = ["trpo", "ppo", "ppo-gamma0.999", "cppo-code", "cppo-code-gamma0.99", "cppo-code-bug"]

    def panel_height(nrows: int, ncols: int, entries: int) -> tuple[float, tuple[int, int]]:
        fig, axes = panel_figure(nrows, ncols, legend_entries=entries)
        for ax in axes.flat:
            for a in algos[: entries - 1]:
                ax.plot([0, 1], [0, 1], label=algo_label(a))
            ax.axvline(0.5, ls="--", label="undisturbed")
        fig.suptitle("a two-line title\nprofile paper-hopper, 7 seeds, 3,000,000 steps per run")
        legend_below(fig, axes)
        h = axes[0, 0].get_position().height * fig.get_figheight()
        plt.close(fig)
        return h, axes.shape

    one_task, shape = panel_height(1, 1, len(algos) + 1)
    assert shape == (1, 1)
    assert one_task >= 1.6  # inches of plot, not a strip under a legend of four rows
    few, _ = panel_height(1, 1, 2)
    assert one_task >= 0.85 * few  # the legend's extra rows got their own room
    fig, axes = panel_figure(2, 5, legend_entries=6)  # lite: one legend row, the old size
    assert axes.shape == (2, 5) and tuple(fig.get_size_inches()) == (18.0, 6.4)
    plt.close(fig)


def test_lagrangian_runs_sorts_variants_by_their_base_algorithm():
    runs = pd.DataFrame(
        {
            "algo": ["ppo", "cppo", "cppo-tuned", "cppo-code", "cppo-code-bug", "pg-cmdp-code",
                     "ppo-gamma0.999"],
            "base_algo": ["ppo", "cppo", "cppo", "cppo-code", "cppo-code", "pg-cmdp-code", "ppo"],
        }
    )  # fmt: skip
    assert T.lagrangian_runs(runs) == (["cppo", "cppo-tuned"], ["cppo-code", "cppo-code-bug"])
    assert T.lagrangian_runs(runs.iloc[0:0]) == ([], [])


def test_the_share_over_training_figure_draws_each_tasks_cells_and_says_when_there_are_none():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import algo_color, algo_label, share_over_training_figure

    steps = [4000, 8000, 12000]
    curve = pd.DataFrame(
        [
            {"algo": a, "env_id": e, "total_steps": t, "median": m, "lo": m / 2, "hi": 2 * m, "n": 3}
            for e, cells in {"Ant-v5": ["cppo-code"], "Swimmer-v5": ["cppo-code", "cppo-code-gamma0.99"]}.items()
            for a in cells
            for t, m in zip(steps, [0.2, 0.01, 0.0005], strict=True)
        ]
    )  # fmt: skip
    fig = share_over_training_figure(curve, "a title", envs=["Hopper-v5", "Ant-v5"])
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == [
        "Ant-v5",
        "Swimmer-v5",
    ]  # the order given, then the rest
    for ax, cells in zip(axes, [["cppo-code"], ["cppo-code", "cppo-code-gamma0.99"]], strict=True):
        assert [ln.get_label() for ln in ax.get_lines()] == [algo_label(c) for c in cells]
        assert [ln.get_color() for ln in ax.get_lines()] == [algo_color(c) for c in cells]
        assert list(ax.get_lines()[0].get_ydata()) == [0.2, 0.01, 0.0005]
        assert ax.get_yscale() == "symlog" and len(ax.collections) == len(cells)  # the bands
        assert ax.get_ylim() == (0, 1)  # one scale on every task
    assert fig.legends and len(fig.legends[0].get_texts()) == 2  # each cell once, under the panels
    plt.close(fig)
    empty = share_over_training_figure(curve.iloc[0:0], "a title")
    assert "no run logs a penalised share yet" in [t.get_text() for t in empty.axes[0].texts]
    plt.close(empty)


def test_the_spearman_scatter_draws_each_task_apart_with_its_own_rho_and_the_note_under_it():
    import matplotlib.pyplot as plt

    from paper_repro.plotting import spearman_scatter_figure

    points = pd.DataFrame(
        [{"algo": "cppo-code", "env_id": e, "seed": s, "x": 0.1 * t + 0.01 * s, "y": 0.2 * t}
         for t, (e, n) in enumerate((("Ant-v5", 3), ("Walker2d-v5", 2))) for s in range(n)]
    )  # fmt: skip
    fig = spearman_scatter_figure(
        points, {"Ant-v5": (0.5, 3)}, "a title", "dose", "drop", "pooled and within"
    )
    (ax,) = fig.axes
    offsets = [c.get_offsets() for c in ax.collections]
    assert [len(o) for o in offsets] == [3, 2]  # one scatter per task, each of its runs
    assert list(offsets[1][:, 1]) == [0.2, 0.2] and list(offsets[0][:, 0]) == [0.0, 0.01, 0.02]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["Ant (ρ = +0.50, 3 runs)", "Walker2d (2 runs)"]  # no row: no rho
    colors = {tuple(c.get_facecolor()[0]) for c in ax.collections}
    assert len(colors) == 2  # the tasks are told apart
    assert "pooled and within" in [t.get_text() for t in fig.texts]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("dose", "drop")
    plt.close(fig)
    empty = spearman_scatter_figure(points.iloc[0:0], {}, "a title", "dose", "drop")
    assert "no run has both measures yet" in [t.get_text() for t in empty.axes[0].texts]
    plt.close(empty)
