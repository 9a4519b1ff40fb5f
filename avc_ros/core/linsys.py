"""Small linear-systems helpers for the observers: exact ZOH discretization, delta-domain pole placement, DARE.

Plain numpy on matrices of at most 6 x 6, evaluated once per design (not per sample), so that the
per-sample loops stay plain Python floats. Nothing here depends on scipy; the tests compare with it.

Why the delta domain: at the sample periods used here (h ~ 1 ms) the discrete poles of an observer
cluster near z = 1, and Ackermann's formula on (A_d, C) is badly conditioned (~ (1/(lambda h))^n).
Writing A_d = I + h A_delta, the pair (A_delta, C) is as well conditioned as the continuous one, and
placing the poles of A_delta - L_delta C at delta_i = (z_i - 1)/h is the same design exactly.
"""

from __future__ import annotations

import math

import numpy as np


def phi_series(a: np.ndarray, h: float) -> np.ndarray:
    """Psi(A h) = sum_k (A h)^k / (k + 1)!, so that expm(A h) = I + h A Psi and int_0^h expm(A s) ds = h Psi.

    Taylor series for ||A h|| <= 0.5; beyond, scaling and squaring of the augmented matrix
    [[A h, I], [0, 0]], whose exponential is [[expm(A h), Psi], [0, I]].
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    ah = a * h
    norm = float(np.max(np.sum(np.abs(ah), axis=0))) if n else 0.0
    if norm > 0.5:
        squarings = int(math.ceil(math.log2(norm / 0.5)))
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = ah
        m[:n, n:] = np.eye(n)
        m /= 2.0**squarings
        term = np.eye(2 * n)
        e = np.eye(2 * n)
        for k in range(1, 30):
            term = term @ m / k
            e = e + term
        for _ in range(squarings):
            e = e @ e
        return e[:n, n:]
    term = np.eye(n)
    out = np.eye(n)
    for k in range(1, 40):
        term = term @ ah / (k + 1)
        out = out + term
        if float(np.max(np.abs(term))) < 1e-18:
            break
    return out


def foh_input_matrix(a: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    """Gamma_1 = int_0^h expm(A (h - s)) B s / h ds = h sum_k (A h)^k / (k + 2)! B.

    With an input that varies linearly over the sample from u_k to u_{k+1} (first-order hold),
    x_{k+1} = A_d x_k + B_d u_k + Gamma_1 (u_{k+1} - u_k).
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    ah = a * h
    term = np.eye(n) / 2.0
    out = term.copy()
    for k in range(1, 40):
        term = term @ ah / (k + 2)
        out = out + term
        if float(np.max(np.abs(term))) < 1e-18:
            break
    return h * out @ np.asarray(b, dtype=float)


def discretize(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_d, B_d, A_delta) of x' = A x + B u with u held over each sample (exact ZOH): A_d = I + h A_delta."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    psi = phi_series(a, h)
    a_delta = a @ psi
    return np.eye(a.shape[0]) + h * a_delta, h * psi @ b, a_delta


def _poly_of_matrix(m: np.ndarray, roots) -> np.ndarray:
    """prod_i (M - r_i I) for real roots r_i."""
    n = m.shape[0]
    out = np.eye(n)
    for r in roots:
        out = out @ (m - r * np.eye(n))
    return out


def ackermann(a: np.ndarray, c: np.ndarray, roots) -> np.ndarray:
    """Observer gain L (column) so that A - L c has the (real) eigenvalues ``roots``; c is a row vector."""
    a = np.asarray(a, dtype=float)
    c = np.asarray(c, dtype=float).reshape(1, -1)
    n = a.shape[0]
    rows = [c]
    for _ in range(n - 1):
        rows.append(rows[-1] @ a)
    obs = np.vstack(rows)
    en = np.zeros((n, 1))
    en[-1, 0] = 1.0
    return _poly_of_matrix(a, roots) @ np.linalg.solve(obs, en)


def current_observer_gain(a: np.ndarray, c: np.ndarray, h: float, rate: float) -> np.ndarray:
    """Gain L of the current (predictor-corrector) observer x+ = x- + L (y - c x-), x- = A_d x + B_d u.

    The estimation error then obeys e+ = (I - L c) A_d e; every eigenvalue is placed at
    z = exp(-rate h) (a repeated pole, rate in rad/s). Designed in the delta domain on the pair
    (A_delta, c A_d): (I - L c) A_d = I + h (A_delta - (L / h) c A_d).
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    ad, _, a_delta = discretize(a, np.zeros((n, 1)), h)
    c = np.asarray(c, dtype=float).reshape(1, -1)
    delta = (math.exp(-rate * h) - 1.0) / h
    l_delta = ackermann(a_delta, c @ ad, [delta] * n)
    return h * l_delta


def dare_filter(a: np.ndarray, c: np.ndarray, q: np.ndarray, r: np.ndarray, iterations: int = 60) -> np.ndarray:
    """Prior steady-state covariance P of the Kalman filter: P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q.

    Structure-preserving doubling algorithm (the filter DARE is the control DARE of (A', C')); it
    converges quadratically, also for the undamped plant model whose poles lie on the unit circle.
    """
    aa = np.asarray(a, dtype=float).T.copy()
    c = np.atleast_2d(np.asarray(c, dtype=float))
    g = c.T @ np.linalg.solve(np.atleast_2d(r), c)
    hh = np.asarray(q, dtype=float).copy()
    n = aa.shape[0]
    eye = np.eye(n)
    for _ in range(iterations):
        w = eye + g @ hh
        winv_a = np.linalg.solve(w, aa)
        winv_g = np.linalg.solve(w, g)
        h_new = hh + aa.T @ hh @ winv_a
        g = g + aa @ winv_g @ aa.T
        aa = aa @ winv_a
        done = float(np.max(np.abs(h_new - hh))) <= 1e-14 * max(1.0, float(np.max(np.abs(h_new))))
        hh = 0.5 * (h_new + h_new.T)
        if done:
            break
    return hh
