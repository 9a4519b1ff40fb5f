"""Quadrature rules and the integration-by-parts expansion against closed forms."""

from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from avc_ros.core.integrals import RULES, Term, iterated_integral, make_integrator, weighted_derivative_terms

H = 0.000884


def cauchy(f, T, order):
    """I_order[f](T) by Cauchy's formula and adaptive quadrature (an independent method)."""
    if order == 0:
        return f(T)
    return quad(lambda s: (T - s) ** (order - 1) * f(s), 0, T, epsabs=0, epsrel=1e-13, limit=200)[0] / factorial(
        order - 1
    )


def test_expansion_matches_the_identity_printed_under_eq18():
    # (int^(3) t^3 z2''') = t^3 z2 - 9 int t^2 z2 + 18 int^(2) t z2 - 6 int^(3) z2
    assert weighted_derivative_terms(3, 3, 3) == [(1.0, 3, 0), (-9.0, 2, 1), (18.0, 1, 2), (-6.0, 0, 3)]
    # (int^(3) t^3 z2') = int^(2) t^3 z2 - 3 int^(3) t^2 z2
    assert weighted_derivative_terms(3, 1, 3) == [(1.0, 3, 2), (-3.0, 2, 3)]
    # eq. (5): m [2 int^(2) x - 4 int t x + t^2 x]
    assert sorted(weighted_derivative_terms(2, 2, 2)) == sorted([(1.0, 2, 0), (-4.0, 1, 1), (2.0, 0, 2)])


def test_expansion_rejects_what_cannot_cancel_initial_conditions():
    with pytest.raises(ValueError):
        weighted_derivative_terms(1, 2, 3)
    with pytest.raises(ValueError):
        weighted_derivative_terms(3, 2, 1)


@pytest.mark.parametrize("power,order", [(0, 1), (2, 2), (3, 3), (5, 5), (0, 4), (4, 0)])
def test_product_rule_is_exact_for_polynomial_signals(power, order):
    n = 57
    t = np.arange(n + 1) * H
    T = t[-1]
    y = 1.0 - 3.0 * t + 40.0 * t**2 + 500.0 * t**5  # degree 5: the quintic interpolant is exact
    exact = cauchy(lambda s: s**power * (1.0 - 3.0 * s + 40.0 * s**2 + 500.0 * s**5), T, order)
    got = iterated_integral(y, H, power, order, "product")
    assert got == pytest.approx(exact, rel=1e-11)


@pytest.mark.parametrize("rule,expected_order", [("trapezoidal", 2), ("simpson", 4), ("product", 6)])
def test_rules_converge_at_their_order(rule, expected_order):
    # error ratio when the step is halved, on a smooth non-polynomial signal
    T = 0.2
    errs = []
    for n in (40, 80):
        h = T / n
        t = np.arange(n + 1) * h
        exact = cauchy(lambda s: s * np.sin(12 * s + 0.3), T, 2)
        errs.append(abs(iterated_integral(np.sin(12 * t + 0.3), h, 1, 2, rule) - exact))
    observed = np.log2(errs[0] / errs[1])
    assert observed > expected_order - 0.6


@settings(max_examples=25, deadline=None)
@given(
    power=st.integers(0, 6),
    order=st.integers(1, 6),
    a=st.floats(-3, 3),
    w=st.floats(1, 40),
    n=st.integers(6, 400),
)
def test_product_rule_matches_cauchy_formula(power, order, a, w, n):
    t = np.arange(n + 1) * H
    T = t[-1]
    exact = cauchy(lambda s: s**power * np.exp(a * s) * np.cos(w * s), T, order)
    got = iterated_integral(np.exp(a * t) * np.cos(w * t), H, power, order, "product")
    scale = cauchy(lambda s: s**power * np.exp(a * s), T, order)  # same kernel, non-oscillating
    assert abs(got - exact) <= 1e-9 * abs(scale)


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(0, 6),
    k=st.integers(0, 4),
    extra=st.integers(0, 2),
    w=st.floats(2, 30),
    phase=st.floats(-3, 3),
)
def test_integration_by_parts_law_holds_for_all_weights(n, k, extra, w, phase):
    """I_N[tau^n y^(k)] from the derivative itself equals its expansion on y (initial conditions cancel)."""
    if n < k:
        n = k
    big_n = k + extra
    steps = 300
    t = np.arange(steps + 1) * H
    y = np.sin(w * t + phase)
    yk = w**k * np.sin(w * t + phase + k * np.pi / 2)  # k-th derivative, analytically
    direct = iterated_integral(yk, H, n, big_n, "product")
    terms = [Term(c, 0, p, j) for c, p, j in weighted_derivative_terms(n, k, big_n)]
    integ = make_integrator([terms], 1, H, "product")
    for v in y:
        integ.push([v])
    expanded = integ.evaluate()[0]
    scale = cauchy(lambda s: s**n * w**k, t[-1], big_n)
    assert abs(direct - expanded) <= 1e-7 * scale


def test_unknown_rule_is_rejected():
    with pytest.raises(ValueError, match="unknown quadrature rule"):
        make_integrator([[Term(1.0, 0, 0, 1)]], 1, H, "midpoint")


@pytest.mark.parametrize("rule", RULES)
def test_restart_forgets_the_past(rule):
    integ = make_integrator([[Term(1.0, 0, 2, 3)]], 1, H, rule)
    for v in np.random.default_rng(1).normal(size=50):
        integ.push([v])
    integ.reset()
    t = np.arange(30) * H
    for v in np.cos(t):
        integ.push([v])
    fresh = iterated_integral(np.cos(t), H, 2, 3, rule)
    assert integ.evaluate()[0] == pytest.approx(fresh, rel=1e-12, abs=1e-300)
