"""Risk measures against independent computations: brute-force minimisation, closed forms, and
the upper-tail mean on continuous-like samples."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paper_repro import risk


def brute_force_cvar(z: np.ndarray, alpha: float, p: np.ndarray | None = None) -> float:
    """min over eta of the Rockafellar-Uryasev objective; the minimum is attained at a sample."""
    p = np.full(z.size, 1.0 / z.size) if p is None else p / p.sum()
    return min(e + np.maximum(z - e, 0.0) @ p / (1 - alpha) for e in z)


def test_var_is_smallest_quantile_with_cdf_at_least_alpha():
    z = np.arange(1.0, 11.0)  # 1..10, each with mass 0.1
    assert risk.value_at_risk(z, 0.9) == 9.0  # F(9) = 0.9 exactly: boundary counts
    assert risk.value_at_risk(z, 0.91) == 10.0
    assert risk.value_at_risk(z, 0.05) == 1.0


def test_cvar_with_integer_tail_is_the_plain_tail_mean():
    z = np.arange(1.0, 11.0)
    assert risk.conditional_value_at_risk(z, 0.8) == pytest.approx((9 + 10) / 2)
    assert risk.conditional_value_at_risk(z, 0.9) == pytest.approx(10.0)


def test_cvar_splits_an_atom_at_var():
    # P(Z=0)=0.5, P(Z=10)=0.5; alpha=0.25: the tail of mass 0.75 has 0.5 at 10 and 0.25 at 0.
    z, p = np.array([0.0, 10.0]), np.array([0.5, 0.5])
    expected = (0.5 * 10 + 0.25 * 0) / 0.75
    assert risk.conditional_value_at_risk(z, 0.25, p) == pytest.approx(expected)
    # The literal E[Z | Z >= VaR] with VaR=0 would give 5.0: we must not return it.
    assert risk.value_at_risk(z, 0.25, p) == 0.0
    assert risk.conditional_value_at_risk(z, 0.25, p) != pytest.approx(5.0)


def test_ties_give_same_value_as_weighted_atoms():
    z = np.array([1.0, 1.0, 1.0, 4.0, 4.0, 7.0])
    zu, counts = np.array([1.0, 4.0, 7.0]), np.array([3.0, 2.0, 1.0])
    for alpha in np.linspace(0.01, 0.99, 37):
        assert risk.conditional_value_at_risk(z, alpha) == pytest.approx(
            risk.conditional_value_at_risk(zu, alpha, counts), abs=1e-12
        )


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.integers(-5, 5), min_size=1, max_size=12),
    st.floats(0.01, 0.99),
)
def test_cvar_matches_brute_force_ru_minimum_on_tied_integers(values, alpha):
    z = np.array(values, dtype=float)
    assert risk.conditional_value_at_risk(z, alpha) == pytest.approx(
        brute_force_cvar(z, alpha), abs=1e-9
    )
    # The minimiser attains the minimum of the objective.
    eta = risk.rockafellar_uryasev_minimizer(z, alpha)
    assert risk.rockafellar_uryasev_objective(z, alpha, eta) == pytest.approx(
        brute_force_cvar(z, alpha), abs=1e-9
    )


def test_objective_is_minimised_at_var_over_a_fine_grid():
    rng = np.random.default_rng(0)
    for _ in range(50):
        z, p = rng.normal(size=20), rng.random(20)
        alpha = rng.uniform(0.05, 0.95)
        grid = np.linspace(z.min() - 1, z.max() + 1, 4001)
        obj = risk.rockafellar_uryasev_objective(z, alpha, grid, p)
        cvar = risk.conditional_value_at_risk(z, alpha, p)
        assert obj.min() >= cvar - 1e-9
        assert obj.min() == pytest.approx(cvar, abs=5e-3)


def test_cvar_of_normal_sample_approaches_closed_form():
    from scipy.stats import norm

    z = np.random.default_rng(1).normal(size=400_000)
    alpha = 0.9
    closed = norm.pdf(norm.ppf(alpha)) / (1 - alpha)
    assert risk.conditional_value_at_risk(z, alpha) == pytest.approx(closed, rel=0.01)


def test_cvar_tends_to_max_as_alpha_to_one():
    z = np.random.default_rng(2).normal(size=50)
    assert risk.conditional_value_at_risk(z, 1 - 1e-9) == pytest.approx(z.max())


def test_lower_tail_mean_is_mean_of_worst_fraction():
    d = np.array([10.0, -3.0, 5.0, 0.0, 7.0, 2.0, 8.0, 1.0, 4.0, 6.0])
    assert risk.lower_tail_mean(d, 0.8) == pytest.approx((-3.0 + 0.0) / 2)
    # -VaR_0.8(-D) = max{z : F_D(z) <= 0.2}: F_D stays at 0.2 on [0, 1), so the sup is 1.
    assert risk.lower_tail_var(d, 0.8) == 1.0
    assert risk.worst_k_mean(d, 3) == pytest.approx((-3 + 0 + 1) / 3)


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), "x"])
def test_alpha_outside_open_interval_is_rejected(alpha):
    with pytest.raises(ValueError, match="alpha"):
        risk.conditional_value_at_risk([1.0, 2.0], alpha)


@pytest.mark.parametrize(
    "samples, message",
    [([], "empty"), ([1.0, math.nan], "NaN"), ([1.0, math.inf], "inf"), ([-math.inf], "inf")],
)
def test_bad_samples_are_rejected_with_the_reason(samples, message):
    for fn in (risk.value_at_risk, risk.conditional_value_at_risk, risk.lower_tail_mean):
        with pytest.raises(ValueError, match=message):
            fn(samples, 0.5)


def test_bad_weights_are_rejected():
    with pytest.raises(ValueError, match="entries"):
        risk.conditional_value_at_risk([1.0, 2.0], 0.5, [1.0])
    with pytest.raises(ValueError, match="non-negative"):
        risk.conditional_value_at_risk([1.0, 2.0], 0.5, [1.0, -1.0])
    with pytest.raises(ValueError, match="zero"):
        risk.conditional_value_at_risk([1.0, 2.0], 0.5, [0.0, 0.0])
    with pytest.raises(ValueError, match="k must be"):
        risk.worst_k_mean([1.0, 2.0], 3)
