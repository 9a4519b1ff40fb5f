"""Model-based refinement of the harmonic estimate with the applied force known (method ``algebraic_ekf``).

The chapter's identifier (section 4) latches omega, F0 and the phase 0.3 s after the start from the
positions alone. With the ECP's encoders (q = 1 / 226630 m) that first value is 20-200 times the
Cramer-Rao bound of the same samples (bench/encoder_bound.py), because the identifier neither uses the
force u the actuator applied nor weighs the two positions by what they carry. Two pieces close the gap:

1. **Output-error polish at the latch** (:func:`output_error_polish`). On the samples buffered since acquisition
   began, fit the seven unknowns (omega, the disturbance's two quadratures and the initial state x1, v1, x2, v2) to
   both measured positions, u known: the maximum-likelihood estimate under white quantization noise. The plant is the
   model of eq. (8) linearised about the samples' mean positions (:func:`augmented_matrices`: the cubic springs'
   tangent stiffness and what it leaves over), what the tangents leave out of the cubic springs entering as known
   forces evaluated on the measured positions (:func:`tangent_remainders`), augmented with the harmonic oscillator of
   the disturbance, f = p, p' = omega q, q' = -omega p; discretised exactly for u held over each sample
   (:func:`~avc_ros.core.linsys.discretize`); the model's Coulomb friction enters as known forces at the velocities
   the positions give (:func:`friction_forces`). For a given omega the positions are linear in the other six unknowns,
   so they are solved by least squares and only omega is searched (variable projection, safeguarded Newton on the
   residual sum of squares from the identifier's latch). The fit also gives the covariance of the estimate and,
   through the same responses, the state and covariance at the newest sample: the extended Kalman filter below starts
   from there.

2. **Extended Kalman filter** (:class:`HarmonicPlantEKF`) on z = (x1, v1, x2, v2, p, q, omega, d1, d2):
   the nonlinear model of eq. (8) (cubic springs included) driven by u on m2, by f = p and a constant force
   d1 on m1 and a constant force d2 on m2, the model's Coulomb friction on each cart (``coulomb1``, ``coulomb2``),
   omega a random walk; the classical frequency-tracking EKF (La
   Scala and Bitmead, IEEE Trans. Signal Processing 44(3), 1996) with the plant in the loop. It refines
   the estimate sample by sample and follows a slow drift.

Both rest on the model. :class:`ModelTrackingEstimator` lets the positions judge it: a fit whose residual
exceeds ``model_gate`` times the sensor's noise, or a filter whose mean normalised innovation exceeds
``innovation_limit``, hands the estimate to the model-free receding windows of
:class:`~avc_ros.core.tracking.AlgebraicTrackingEstimator` (exactly its refinement, from that sample on).
Change detection and re-acquisition are that estimator's too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .compiled import kernel
from .estimator import TRACKING, HarmonicEstimate
from .linsys import discretize
from .params import Param
from .plant import COULOMB_VELOCITY, TwoDofParameters
from .state import CartState
from .tracking import PARAMS as TRACKING_PARAMS
from .tracking import AlgebraicTrackingEstimator
from .velocity import linear_model

#: Order of the filter's state: the carts, the disturbance oscillator, omega and the constant forces on m1, m2.
STATE = ("x1", "v1", "x2", "v2", "p", "q", "omega", "d1", "d2")
N = len(STATE)


def augmented_matrices(
    model: TwoDofParameters, omega: float, x1_bar: float = 0.0, r_bar: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, c) of the plant of eq. (8) linearised about x1 = ``x1_bar``, x2 - x1 = ``r_bar`` (m), with the
    disturbance oscillator; state (x1, v1, x2, v2, p, q):

        m1 x1'' = -K1 x1 + K2 (x2 - x1) + c2 (v2 - v1) - c1 v1 + p + e1,
        m2 x2'' = u - K2 (x2 - x1) - c2 (v2 - v1) + e2,
        p' = omega q,  q' = -omega p,

    K1 = k1 + 3 k1p x1_bar^2 and K2 = k2 + 3 k2p r_bar^2 the springs' tangent stiffnesses, e1 = 2 k1p x1_bar^3 -
    2 k2p r_bar^3 and e2 = 2 k2p r_bar^3 (N) what the tangents leave over. Held at 10 mm, the primary needs
    r = 50 mm of the absorber spring, whose tangent is then 0.19 % stiffer than k2: too much to leave out at
    the 1e-3 level. ``b`` is the input column of u (N), ``c`` the constant input."""
    m = model
    tangent = replace(m, k1=m.k1 + 3.0 * m.k1p * x1_bar * x1_bar, k2=m.k2 + 3.0 * m.k2p * r_bar * r_bar)
    a = np.zeros((6, 6))
    a[:4, :4] = linear_model(tangent)[0]
    a[1, 4] = 1.0 / m.m1
    a[4, 5] = omega
    a[5, 4] = -omega
    b = np.zeros(6)
    b[3] = 1.0 / m.m2
    c = np.zeros(6)
    c[1] = (2.0 * m.k1p * x1_bar**3 - 2.0 * m.k2p * r_bar**3) / m.m1
    c[3] = 2.0 * m.k2p * r_bar**3 / m.m2
    return a, b, c


def tangent_remainders(model: TwoDofParameters, x1, x2, present, x1_bar: float, r_bar: float):
    """What the springs' tangents at (x1_bar, r_bar) leave out, as known forces (N) on m1 and m2 over each interval.

    k1p x1^3 = 3 k1p x1_bar^2 x1 - 2 k1p x1_bar^3 + R1 with R1 = k1p (x1 - x1_bar)^2 (x1 + 2 x1_bar), and the same
    for the absorber spring in r = x2 - x1 (R2): the force on m1 is R2 - R1, on m2 -R2 (eq. 8's signs). Evaluated
    on the measured positions (their noise enters only through the small curvature) and averaged over each
    interval's two ends; an interval next to a lost sample takes its one known end. Over a window of a second
    the absorber swings +-10 mm about r = 50 mm, and this remainder moves x2 by microns: more than the encoder's
    noise, so the fit over a long buffer needs it (omega 1.2e-4 against 1.3e-5 in the worst encoder case at 1 s).
    """
    x1 = np.where(present, x1, np.nan)
    r = np.where(present, x2 - x1, np.nan)
    r1 = model.k1p * (x1 - x1_bar) ** 2 * (x1 + 2.0 * x1_bar)
    r2 = model.k2p * (r - r_bar) ** 2 * (r + 2.0 * r_bar)
    out = []
    for f in (r2 - r1, -r2):
        a, b = f[:-1], f[1:]
        mid = np.where(np.isfinite(a) & np.isfinite(b), 0.5 * (a + b), np.where(np.isfinite(a), a, b))
        out.append(np.nan_to_num(mid))
    return out


def friction_half_window(sigma: float, h: float) -> int:
    """Samples w on each side of an interval in the central difference that gives the polish's friction its velocity
    (:func:`friction_forces`): the 2 w + 1 samples span the time that three counts of a quantizer of this noise
    (count q = sqrt(12) ``sigma``, m) take at the friction's velocity scale ``COULOMB_VELOCITY``, so that the sign of
    a slow velocity is not read from one held count. 7 for the ECP's encoders at its sample period ``h`` (s): 15
    samples, 13 ms, short against a period of the disturbance (0.5 s at 12 rad/s; the difference is exact for a
    quadratic). 0 (the one-sample difference) for positions known to far below a micron. With the one-sample
    difference, encoder cases of bench/identify_bench.py (development seed 1) kept 80 um of steady error where 2 um
    was left."""
    span = 3.0 * math.sqrt(12.0) * float(sigma) / COULOMB_VELOCITY / float(h)
    return max(0, min(64, math.ceil((span - 1.0) / 2.0)))


def friction_forces(model: TwoDofParameters, h: float, x1, x2, present, half_window: int = 0):
    """The model's Coulomb friction (:func:`~avc_ros.core.plant.coulomb_force`) as known forces (N) on m1 and m2 over
    each interval, at the velocity the measured positions give about its midpoint: the central difference (x_k+1+w -
    x_k-w) / ((2 w + 1) h) (m/s) with w = ``half_window`` (:func:`friction_half_window`); near the record's ends and
    its lost samples, the one-sample difference, and zero over an interval next to a lost sample."""
    w = int(half_window)
    out = []
    for x, amplitude in ((x1, model.coulomb1), (x2, model.coulomb2)):
        if not amplitude:
            out.append(np.zeros(len(x) - 1))
            continue
        xx = np.where(present, x, np.nan)
        v = np.diff(xx) / h
        if w > 0 and len(xx) > 2 * w + 1:
            central = (xx[2 * w + 1 :] - xx[: len(xx) - 2 * w - 1]) / ((2 * w + 1) * h)  # intervals w .. n - 2 - w
            inner = v[w : len(v) - w]
            v[w : len(v) - w] = np.where(np.isfinite(central), central, inner)
        out.append(np.nan_to_num(-amplitude * np.tanh(v / COULOMB_VELOCITY)))
    return out


def _powers(ad: np.ndarray, n: int, block: int = 32) -> np.ndarray:
    """Ad^k for k = 0 .. n - 1, shape (n, 6, 6): ``block`` powers by products, then block by block (about n / 32
    batched products instead of n)."""
    d = ad.shape[0]
    small = np.empty((block, d, d))
    small[0] = np.eye(d)
    for i in range(1, block):
        small[i] = ad @ small[i - 1]
    step = ad @ small[-1]
    blocks = -(-n // block)
    out = np.empty((blocks * block, d, d))
    big = np.eye(d)
    for j in range(blocks):
        out[j * block : (j + 1) * block] = big @ small
        big = step @ big
    return out[:n]


def _responses(model, h, u, omega, x1_bar=0.0, r_bar=0.0, extra=None, constant_forces=False):
    """Responses of the augmented plant to its six unit initial states, to a unit force over each interval whose
    force is not known (NaN in ``u``), with ``constant_forces`` to a unit constant force on m1 and one on m2 from
    the first sample on, and to the known forces (and the linearisation's constant) from rest.

    Returns (g, z_end): g (n, 2, 7 + m + c) the positions (x1, x2) at every sample for each column (six initial
    states, m unknown forces, c = 2 constant forces or 0, the known response last), z_end (6, 7 + m + c) the state
    at the last sample. ``u[k]``
    is held over [t_k, t_k+1]; there are n = len(u) + 1 samples. ``extra`` (optional): two more known forces
    (N) on m1 and on m2 over each interval, in the known response (:func:`tangent_remainders`). The state
    responses are the powers of the discrete transition (:func:`_powers`), the forced ones their convolution
    with the forces.
    """
    a, b, c = augmented_matrices(model, omega, x1_bar, r_bar)
    f1 = np.zeros(6)
    f1[1] = 1.0 / model.m1
    f2 = np.zeros(6)
    f2[3] = 1.0 / model.m2
    ad, bd, _ = discretize(a, np.column_stack((b, c, f1, f2)), h)
    n = len(u) + 1
    unknown = np.flatnonzero(~np.isfinite(u))
    m = len(unknown)
    known = np.where(np.isfinite(u), u, 0.0)
    pw = _powers(ad, n)
    imp = pw @ bd  # (n, 6, 4): Ad^k times the input columns (u, the constant, a force on m1, on m2)
    nc = 2 if constant_forces else 0
    g = np.zeros((n, 2, 7 + m + nc))
    g[:, :, :6] = pw[:, 0:3:2, :]
    for i, row in enumerate((0, 2)):
        # position at k from the forces held over [j, j+1], j < k: sum_j Ad^(k-1-j) b u_j
        g[1:, i, -1] = np.convolve(imp[:, row, 0], known)[: n - 1] + np.cumsum(imp[: n - 1, row, 1])
        if extra is not None:
            on_m1 = np.convolve(imp[:, row, 2], extra[0])[: n - 1]
            g[1:, i, -1] += on_m1 + np.convolve(imp[:, row, 3], extra[1])[: n - 1]
    if m:
        lag = np.arange(n)[:, None] - 1 - unknown[None, :]  # (n, m): k - 1 - j
        after = lag >= 0
        g[:, :, 6 : 6 + m] = np.where(after[:, None, :], imp[np.maximum(lag, 0), 0:3:2, 0].transpose(0, 2, 1), 0.0)
    for j in range(nc):  # a unit force on m1 (j = 0) or m2 held from t_0: position at k, sum_{i<k} Ad^i f
        g[1:, :, 6 + m + j] = np.cumsum(imp[: n - 1, 0:3:2, 2 + j], axis=0)
    z_end = np.zeros((6, 7 + m + nc))
    z_end[:, :6] = pw[n - 1]
    for j in range(nc):
        z_end[:, 6 + m + j] = imp[: n - 1, :, 2 + j].sum(axis=0)
    z_end[:, -1] = imp[n - 2 :: -1, :, 0].T @ known + imp[: n - 1, :, 1].sum(axis=0) if n > 1 else 0.0
    if extra is not None and n > 1:
        z_end[:, -1] += imp[n - 2 :: -1, :, 2].T @ extra[0] + imp[n - 2 :: -1, :, 3].T @ extra[1]
    if m:
        z_end[:, 6 : 6 + m] = imp[n - 2 - unknown, :, 0].T
    return g, z_end


@dataclass(frozen=True)
class PolishResult:
    """What :func:`output_error_polish` found: omega (rad/s), the state (x1, v1, x2, v2, p, q) and the covariance
    of (state, omega) at the last sample (7 x 7; with the constant forces, 9 x 9 of (state, omega, d1, d2), the
    filter's :data:`STATE` order), the residual rms (m), the evaluations it took and the constant forces (d1, d2)
    on m1, m2 (N; None when they were not fitted)."""

    omega: float
    state: np.ndarray
    covariance: np.ndarray
    rms: float
    evaluations: int
    forces: tuple[float, float] | None = None


def output_error_polish(
    model: TwoDofParameters,
    sample_period: float,
    x1,
    x2,
    u,
    omega0: float,
    sigma: float,
    omega_min: float = 0.1,
    omega_max: float = 1000.0,
    iterations: int = 8,
    present=None,
    remainders: bool = True,
    constant_forces: bool = False,
) -> PolishResult | None:
    """Output-error fit of (omega, x1(0), v1(0), x2(0), v2(0), p(0), q(0)) to measured positions (module docstring).

    ``x1``, ``x2`` (m): the positions at n samples t_0 + k h; ``u`` (N): the n - 1 forces held between them,
    NaN where a force is not known (its state was lost with the force it reported): each such force is one more
    unknown of the fit, so that a guess never biases it;
    ``omega0`` (rad/s): the start of the search (the algebraic identifier's latch); ``sigma`` (m): the
    positions' noise standard deviation (for an encoder q / sqrt(12)); the covariance uses the larger of sigma^2
    and the residual variance. ``present`` (bool per sample, optional) marks the samples that arrived: the others'
    positions are ignored (their forces must still be given). ``remainders``: what the springs' tangents leave out
    enters as known forces (:func:`tangent_remainders`; False: the tangent model alone). ``constant_forces``: a
    constant force on each cart from the first sample on is two more unknowns (the filter's d1, d2). With the
    initial state free they hold any constant offset of the measured positions too (an encoder's count grid
    against the rest position: a static shift b of (x1, x2) is the forces d1 = (k1 + k2) b1 - k2 b2, d2 = k2 (b2 -
    b1) on the linear plant). Returns None when the data cannot carry a fit (too short, singular, not finite).
    """
    x1 = np.asarray(x1, dtype=float)
    x2 = np.asarray(x2, dtype=float)
    u = np.asarray(u, dtype=float)
    n = len(x1)
    keep = np.ones(n, dtype=bool) if present is None else np.asarray(present, dtype=bool)
    if len(x2) != n or len(u) != n - 1 or len(keep) != n or keep.sum() < 16 or not omega_min <= omega0 <= omega_max:
        return None
    if np.sum(~np.isfinite(u)) > n // 4:  # more unknown forces than the positions can carry
        return None
    rows = np.repeat(keep, 2)
    meas = np.stack((x1, x2), axis=-1).reshape(-1)[rows]
    h = float(sample_period)
    x1_bar, r_bar = float(np.mean(x1[keep])), float(np.mean((x2 - x1)[keep]))
    evaluations = 0
    extra = tangent_remainders(model, x1, x2, keep, x1_bar, r_bar) if remainders else None
    if model.coulomb1 or model.coulomb2:
        friction = friction_forces(model, h, x1, x2, keep, friction_half_window(sigma, h))
        extra = friction if extra is None else [e + f for e, f in zip(extra, friction, strict=True)]

    def fit(omega):
        nonlocal evaluations
        evaluations += 1
        g, z_end = _responses(model, h, u, omega, x1_bar, r_bar, extra, constant_forces)
        g = g.reshape(-1, g.shape[-1])[rows]
        gl = g[:, :-1]
        scale = np.sqrt(np.sum(gl * gl, axis=0))
        scale[scale == 0.0] = 1.0
        theta, *_ = np.linalg.lstsq(gl / scale, meas - g[:, -1], rcond=None)
        theta = theta / scale
        pred = gl @ theta + g[:, -1]
        r = meas - pred
        return float(r @ r), theta, g, z_end

    w = float(omega0)
    d = 0.01 * w
    try:
        for _ in range(iterations):
            s0, sp, sm = fit(w)[0], fit(w + d)[0], fit(w - d)[0]
            curv = sp - 2.0 * s0 + sm
            if curv > 0.0:
                step = -d * (sp - sm) / (2.0 * curv)
                step = max(-3.0 * d, min(3.0 * d, step))
            else:
                step = 2.0 * d if sp < sm else -2.0 * d
            w = min(omega_max, max(omega_min, w + step))
            if abs(step) < 1e-7 * w:
                break
            d = max(1e-6 * w, min(d, 2.0 * abs(step)))
        rss, theta, g, z_end = fit(w)
        dw = 1e-5 * w
        _, _, gp, zp = fit(w + dw)
        _, _, gm, zm = fit(w - dw)
    except (np.linalg.LinAlgError, FloatingPointError):
        return None
    full = np.append(theta, 1.0)
    dpred = ((gp - gm) @ full) / (2.0 * dw)
    jac = np.column_stack((dpred, g[:, :-1]))  # d(positions)/d(omega, theta); theta: the state, unknown forces
    var = max(sigma * sigma, rss / max(1, len(meas) - jac.shape[1]))
    scale = np.sqrt(np.sum(jac * jac, axis=0))
    if not np.all(scale > 0.0):
        return None
    # the covariance var (J^T J)^-1 as root root^T from the SVD of the column-scaled J = U S V^T D: root = D^-1 V S^-1,
    # positive semi-definite by construction. Inverting the normal matrix instead gave an indefinite one when many
    # forces were unknown (a recorded UDP run, 34 states lost at the latch: an eigenvalue -4.7e-6 and a negative
    # variance of x2), and the filter started from it diverged to omega = 224 rad/s within 50 ms.
    try:
        _, sv, vt = np.linalg.svd(jac / scale, full_matrices=False)
    except np.linalg.LinAlgError:
        return None
    if not sv[-1] > 0.0:
        return None
    root = (vt.T / sv) / scale[:, None]
    state = z_end @ full
    nc = 2 if constant_forces else 0
    sens = np.zeros((7 + nc, jac.shape[1]))  # d(x1, v1, x2, v2, p, q, omega at the end[, d1, d2])/d(omega, theta)
    sens[:6, 0] = ((zp - zm) @ full) / (2.0 * dw)
    sens[:6, 1:] = z_end[:, :-1]
    sens[6, 0] = 1.0
    for j in range(nc):  # the constant forces are the last of theta
        sens[7 + j, jac.shape[1] - nc + j] = 1.0
    end_root = sens @ root
    p_end = end_root @ end_root.T * var
    if not (np.all(np.isfinite(state)) and np.all(np.isfinite(p_end)) and math.isfinite(w)):
        return None
    forces = (float(theta[-2]), float(theta[-1])) if constant_forces else None
    return PolishResult(w, state, p_end, math.sqrt(rss / len(meas)), evaluations, forces)


@kernel
def _ekf_rates(x1, v1, x2, v2, p, q, w, d1, d2, u, prm):
    """(x1', v1', x2', v2', p', q') of the filter's model (:class:`HarmonicPlantEKF`): eq. (8) with its cubic springs,
    u (N) on m2, the disturbance p and the constant d1 on m1, d2 on m2, and the model's Coulomb friction on each
    cart (:func:`~avc_ros.core.plant.coulomb_force`, as the plant); ``prm`` = (h, m1, m2, k1, k1p, k2, k2p, c1, c2,
    coulomb1, coulomb2) in SI units."""
    m1, m2, k1, k1p, k2, k2p, c1, c2 = prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7], prm[8]
    r = x2 - x1
    coupling = k2 * r + k2p * r * r * r + c2 * (v2 - v1)
    friction1 = prm[9] * math.tanh(v1 * (1.0 / COULOMB_VELOCITY)) if prm[9] != 0.0 else 0.0
    friction2 = prm[10] * math.tanh(v2 * (1.0 / COULOMB_VELOCITY)) if prm[10] != 0.0 else 0.0
    return (
        v1,
        (coupling - k1 * x1 - k1p * x1 * x1 * x1 - c1 * v1 - friction1 + p + d1) * (1.0 / m1),
        v2,
        (u - coupling - friction2 + d2) * (1.0 / m2),
        w * q,
        -w * p,
    )


@kernel
def _ekf_predict(z, cov, ah, q_diag, g, prm, u, force_var, springs):
    """The filter's prediction in place (:meth:`HarmonicPlantEKF.predict`): the mean ``z`` (9) by one RK4 step under
    u held; A h (``ah``, 9 x 9) at the prior mean, its springs' entries only with ``springs``; ``cov`` = F cov F^T +
    diag(``q_diag``) + ``force_var`` g g^T with F = I + A h + (A h)^2 / 2."""
    h, m1, m2, k1, k1p, k2, k2p = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    x1, v1, x2, v2, p, q, w, d1, d2 = z[0], z[1], z[2], z[3], z[4], z[5], z[6], z[7], z[8]
    a1 = _ekf_rates(x1, v1, x2, v2, p, q, w, d1, d2, u, prm)
    hh = 0.5 * h
    a2 = _ekf_rates(
        x1 + hh * a1[0], v1 + hh * a1[1], x2 + hh * a1[2], v2 + hh * a1[3], p + hh * a1[4], q + hh * a1[5],
        w, d1, d2, u, prm,
    )  # fmt: skip
    a3 = _ekf_rates(
        x1 + hh * a2[0], v1 + hh * a2[1], x2 + hh * a2[2], v2 + hh * a2[3], p + hh * a2[4], q + hh * a2[5],
        w, d1, d2, u, prm,
    )  # fmt: skip
    a4 = _ekf_rates(
        x1 + h * a3[0], v1 + h * a3[1], x2 + h * a3[2], v2 + h * a3[3], p + h * a3[4], q + h * a3[5],
        w, d1, d2, u, prm,
    )  # fmt: skip
    if springs:  # the springs' tangent stiffness (it moves by 0.2 % of k2 over the whole travel)
        r = x2 - x1
        kr = (k2 + 3.0 * k2p * r * r) * h
        ah[1, 0] = (-kr - (k1 + 3.0 * k1p * x1 * x1) * h) / m1
        ah[1, 2] = kr / m1
        ah[3, 0] = kr / m2
        ah[3, 2] = -kr / m2
    if prm[9] != 0.0 or prm[10] != 0.0:  # the friction's slope at the prior velocities (the damping's entries)
        c1, c2 = prm[7], prm[8]
        t1, t2 = math.tanh(v1 * (1.0 / COULOMB_VELOCITY)), math.tanh(v2 * (1.0 / COULOMB_VELOCITY))
        ah[1, 1] = -(c1 + c2 + prm[9] * (1.0 - t1 * t1) * (1.0 / COULOMB_VELOCITY)) * h / m1
        ah[3, 3] = -(c2 + prm[10] * (1.0 - t2 * t2) * (1.0 / COULOMB_VELOCITY)) * h / m2
    ah[4, 5] = w * h
    ah[4, 6] = q * h
    ah[5, 4] = -w * h
    ah[5, 6] = -p * h
    h6 = h / 6.0
    z[0] = x1 + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0])
    z[1] = v1 + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1])
    z[2] = x2 + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2])
    z[3] = v2 + h6 * (a1[3] + 2.0 * (a2[3] + a3[3]) + a4[3])
    z[4] = p + h6 * (a1[4] + 2.0 * (a2[4] + a3[4]) + a4[4])
    z[5] = q + h6 * (a1[5] + 2.0 * (a2[5] + a3[5]) + a4[5])
    n = z.shape[0]
    f = np.empty((n, n))  # F = A h (A h / 2 + I) + I
    for i in range(n):
        for j in range(n):
            s = ah[i, j]
            for k in range(n):
                s += ah[i, k] * (0.5 * ah[k, j])
            f[i, j] = s + 1.0 if i == j else s
    fp = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += f[i, k] * cov[k, j]
            fp[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += fp[i, k] * f[j, k]
            if i == j:
                s += q_diag[i]
            if force_var > 0.0:
                s += force_var * (g[i] * g[j])
            cov[i, j] = s


@kernel
def _ekf_correct(z, cov, y1, y2, r1, r2, symmetrize):
    """The filter's measurement update in place (:meth:`HarmonicPlantEKF.correct`) with x1 = y1, x2 = y2 (m) of
    variances r1, r2 (m^2); ``symmetrize``: cov = (cov + cov^T) / 2 afterwards. Returns (nu^T S^-1 nu, the sum of
    the new mean), or (NaN, the sum) with nothing changed if S is degenerate."""
    n = z.shape[0]
    s11, s12, s22 = cov[0, 0] + r1, cov[0, 2], cov[2, 2] + r2
    det = s11 * s22 - s12 * s12
    if not det > 0.0:
        return math.nan, z.sum()
    e1, e2 = y1 - z[0], y2 - z[2]
    nis = (s22 * e1 * e1 - 2.0 * s12 * e1 * e2 + s11 * e2 * e2) / det
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    hp = np.empty((2, n))  # H P: rows 0 and 2 of P (= P H^T transposed, P symmetric)
    gain = np.empty((2, n))  # K^T = S^-1 H P
    for j in range(n):
        hp[0, j], hp[1, j] = cov[0, j], cov[2, j]
        gain[0, j] = i11 * hp[0, j] + i12 * hp[1, j]
        gain[1, j] = i12 * hp[0, j] + i22 * hp[1, j]
    total = 0.0
    for j in range(n):
        z[j] += e1 * gain[0, j] + e2 * gain[1, j]
        total += z[j]
    for i in range(n):
        for j in range(n):
            cov[i, j] -= gain[0, i] * hp[0, j] + gain[1, i] * hp[1, j]
    if symmetrize:
        for i in range(n):
            for j in range(i + 1, n):
                cov[i, j] = cov[j, i] = 0.5 * (cov[i, j] + cov[j, i])
    return nis, total


@kernel
def _ekf_step(z, cov, ah, q_diag, g, prm, u, force_var, springs, y1, y2, r1, r2, symmetrize):
    """:func:`_ekf_predict` then :func:`_ekf_correct` in one call (the sample with nothing lost)."""
    _ekf_predict(z, cov, ah, q_diag, g, prm, u, force_var, springs)
    return _ekf_correct(z, cov, y1, y2, r1, r2, symmetrize)


class HarmonicPlantEKF:
    """Extended Kalman filter on z = (x1, v1, x2, v2, p, q, omega, d1, d2) (:data:`STATE`), u known, x1 and x2
    measured.

    Model: eq. (8) with its cubic springs and the model's Coulomb friction (as the plant's), driven by u on m2, by the
    disturbance f = p and a constant force d1 on m1 and by a constant force d2 on m2 (d1 and d2 absorb what a
    stiffness error does at a set-point away from zero); the oscillator p' = omega q, q' = -omega p; omega, d1 and d2
    random walks. Mean: one RK4 step per sample under the force held over the sample (the plant's own hold);
    covariance: F = I + A h + (A h)^2 / 2, A the Jacobian at the prior mean. Process noise: random walks of the
    accelerations (``accel_noise``, m/s^2 per sqrt(s): model error), of p and q (``force_walk``, N per sqrt(s)), of
    omega (``omega_walk``, rad/s per sqrt(s)) and of d1, d2 (``bias_walk``, N per sqrt(s)); ``position_noise`` (m) is
    the sensor's standard deviation. ``z`` (numpy, 9) and ``p`` (9 x 9) are the mean and the covariance; each step is
    one compiled kernel (:mod:`~avc_ros.core.compiled`): a few microseconds, where the same arithmetic in numpy and
    Python floats took about 35.
    """

    def __init__(
        self,
        model,
        sample_period,
        position_noise,
        omega_walk,
        force_walk,
        accel_noise,
        bias_walk,
        bias_std,
        x1_noise_factor=1.0,
    ):
        self.model = m = model
        self.h = h = float(sample_period)
        self.r = float(position_noise) ** 2
        self.r1 = self.r * float(x1_noise_factor) ** 2
        qa, qf, qw, qd = (float(v) ** 2 * h for v in (accel_noise, force_walk, omega_walk, bias_walk))
        self._q_diag = np.array([0.0, qa, 0.0, qa, qf, qf, qw, qd, qd])
        self.bias_var = float(bias_std) ** 2
        self._prm = np.array([h, m.m1, m.m2, m.k1, m.k1p, m.k2, m.k2p, m.c1, m.c2, m.coulomb1, m.coulomb2], dtype=float)
        self.z = np.zeros(N)
        self.p = np.eye(N)
        # A h at the origin; predict() writes the entries that depend on the state
        a = np.zeros((N, N))
        a[:4, :4] = linear_model(m)[0]
        a[1, 4] = a[1, 7] = 1.0 / m.m1
        a[3, 8] = 1.0 / m.m2
        self._ah = a * h
        self._force_column = np.zeros(N)  # d(state after a sample)/d(u held over it), to the leading order in h
        self._force_column[2] = 0.5 * h * h / m.m2
        self._force_column[3] = h / m.m2
        self._count = 0
        self._p_finite = True
        self._z_sum = 0.0
        # compile (or load) the estimator's two kernels now, on copies, not at the first sample after the latch
        # (predict alone: across lost samples; correct alone is not in the loop)
        _ekf_predict(self.z.copy(), self.p.copy(), self._ah.copy(), self._q_diag, self._force_column, self._prm, 0.0,
                     0.0, True)  # fmt: skip
        _ekf_step(self.z.copy(), self.p.copy(), self._ah.copy(), self._q_diag, self._force_column, self._prm, 0.0, 0.0,
                  True, 0.0, 0.0, self.r1, self.r, True)  # fmt: skip

    @property
    def q(self) -> np.ndarray:
        """The process noise per sample (9 x 9, diagonal)."""
        return np.diag(self._q_diag)

    def start(self, state, omega, covariance, forces=None) -> None:
        """Start from (x1, v1, x2, v2, p, q), omega and the 7 x 7 covariance of (state, omega); the constant forces
        d1, d2 from 0 with the standard deviation ``bias_std``, or from ``forces`` (N) with a 9 x 9 covariance of
        (state, omega, d1, d2) (a polish that fitted them)."""
        d1, d2 = (0.0, 0.0) if forces is None else map(float, forces)
        self.z = np.array([*map(float, state), float(omega), d1, d2])
        self.p = np.zeros((N, N))
        cov = np.asarray(covariance)
        self.p[: len(cov), : len(cov)] = cov
        if len(cov) < N:
            self.p[7, 7] = self.p[8, 8] = self.bias_var
        self._p_finite = bool(np.all(np.isfinite(self.p)))
        self._z_sum = float(self.z.sum())
        self._count = 0

    def move_mean(self, state, omega, forces=None) -> None:
        """Replace (x1, v1, x2, v2, p, q) and omega of the mean, and d1, d2 if ``forces`` (N) are given (the state
        of a fit that had them holds only with them); the covariance stays."""
        self.z[:6] = [float(v) for v in state]
        self.z[6] = float(omega)
        if forces is not None:
            self.z[7:9] = [float(v) for v in forces]
        self._z_sum = float(self.z.sum())

    def predict(self, u: float, force_std: float = 0.0) -> None:
        """Propagate over one sample with the force u (N) held; ``force_std`` (N): how uncertain u is (a force the
        lost state reported), added as the process noise of a force on m2 held over the sample. The springs'
        tangent stiffness in the Jacobian is refreshed every 32 samples (the oscillator's entries every sample)."""
        fs = float(force_std)
        _ekf_predict(
            self.z, self.p, self._ah, self._q_diag, self._force_column, self._prm, float(u), fs * fs,
            self._count % 32 == 0,
        )  # fmt: skip

    def correct(self, y1: float, y2: float) -> float:
        """Measurement update with the positions x1 = y1, x2 = y2 (m). Returns the normalised innovation squared
        nu^T S^-1 nu (2 on average when the model holds), or NaN (nothing changed) if S is degenerate."""
        symmetrize = (self._count + 1) % 64 == 0  # every 64 updates: symmetric again, and checked
        return self._updated(
            _ekf_correct(self.z, self.p, float(y1), float(y2), self.r1, self.r, symmetrize), symmetrize
        )

    def step(self, u: float, y1: float, y2: float, force_std: float = 0.0) -> float:
        """:meth:`predict` with the force u (N) then :meth:`correct` with the positions y1, y2 (m), in one kernel call.
        Returns the normalised innovation squared (or NaN, the prediction made and the update not)."""
        fs = float(force_std)
        symmetrize = (self._count + 1) % 64 == 0
        out = _ekf_step(
            self.z, self.p, self._ah, self._q_diag, self._force_column, self._prm, float(u), fs * fs,
            self._count % 32 == 0, float(y1), float(y2), self.r1, self.r, symmetrize,
        )  # fmt: skip
        return self._updated(out, symmetrize)

    def _updated(self, out, symmetrize: bool) -> float:
        """The bookkeeping after an update kernel returned (nis, the mean's sum): the count, the covariance's check
        (a NaN reaches the mean within a step; a degenerate innovation covariance fails it at once)."""
        nis, self._z_sum = out
        if math.isnan(nis):  # S = H P H^T + R not positive definite: P is no longer a covariance (not finite below)
            self._p_finite = False
            return nis
        self._count += 1
        if symmetrize:
            self._p_finite = bool(np.all(np.isfinite(self.p)))
        return nis

    @property
    def finite(self) -> bool:
        """The mean is finite (its sum is) and the covariance was at its last check."""
        return math.isfinite(self._z_sum) and self._p_finite


REFINE_PARAMS: dict[str, Param] = {
    "position_noise": Param(
        1.0 / 226630.0 / math.sqrt(12.0),
        "m, standard deviation of the measured positions the polish and the filter assume (ECP encoder: q/sqrt(12))",
        "positive",
    ),
    "algebraic_ekf_omega_walk": Param(1e-4, "rad/s per sqrt(s), random walk of omega in the filter", "positive"),
    "algebraic_ekf_force_walk": Param(
        1e-3, "N per sqrt(s), random walk of the disturbance quadratures p, q", "positive"
    ),
    "algebraic_ekf_accel_noise": Param(
        1e-4, "m/s^2 per sqrt(s), process noise on the accelerations (model error)", "positive"
    ),
    "algebraic_ekf_bias_walk": Param(
        3e-3, "N per sqrt(s), random walk of the constant forces d1, d2 on the carts", "positive"
    ),
    "algebraic_ekf_x1_noise_factor": Param(
        5.0,
        "the filter assumes x1's noise this many times position_noise: held still by the loop, x1's quantization "
        "error is a bias (lag-1 correlation 0.8-0.9, bench/encoder_bound.py), not white noise",
        "positive",
        low=1.0,
    ),
    "algebraic_ekf_bias_std": Param(0.1, "N, initial standard deviation of d1 and d2", "positive"),
    "model_gate": Param(
        3.0,
        "the polish's residual rms over position_noise above which the model is rejected at a latch (the estimator "
        "then refines as algebraic_tracking)",
        "positive",
    ),
    "innovation_limit": Param(
        20.0,
        "mean normalised innovation squared of the filter (2 when the model holds) above which it hands over to the "
        "model-free refinement until the next change",
        "positive",
    ),
    "innovation_window": Param(0.2, "s, time constant of the mean of the normalised innovation squared", "positive"),
    "unknown_force_std": Param(
        1.0,
        "N, the filter's uncertainty of a force it was not told (the state that reported it was lost): it predicts "
        "with the newest force held; the fit makes each such force an unknown of its own",
        "positive",
    ),
    "polish_inflation": Param(
        4.0, "factor on the polish's covariance when the filter starts from it (the fit is linearised)", "positive"
    ),
    "polish_constant_forces": Param(
        True,
        "the refit (refit_time) also fits a constant force on each cart, the filter's d1, d2, which it then takes "
        "with the state: with the initial state they hold a constant offset of the measured positions, e.g. an "
        "encoder's count grid against the rest position (closed loop, grid random: omega at 1 s 22x -> 1.3x the "
        "bound); the polish at the latch does not (two more unknowns in 0.3 s cost it 6x)",
    ),
    "refit_time": Param(
        1.0,
        "s: once the buffer holds this long a stretch since acquisition began (or since a change), the polish runs "
        "again on all of it and the filter's mean moves to its result, once (0 = never)",
        "nonnegative",
    ),
}


class ModelTrackingEstimator(AlgebraicTrackingEstimator):
    """Acquisition by the chapter's identifier, an output-error polish at the latch, then the EKF (module docstring).

    Change detection and re-acquisition are those of ``algebraic_tracking`` (its phi residual); a detected change
    stops the filter, and the next latch (short windows) is polished on the samples since the change. Should the
    polish fail, the estimator refines as ``algebraic_tracking`` does. Per sample while tracking: one filter step
    (two compiled kernels, about 6 us) plus the residual every ``tracker_stride`` samples.
    """

    name = "algebraic_ekf"
    PARAMS = {**TRACKING_PARAMS, **REFINE_PARAMS}

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        def get(key):
            return params.get(key, self.PARAMS[key].default)

        self.sigma = float(get("position_noise"))
        self.gate = float(get("model_gate"))
        self.nis_limit = float(get("innovation_limit"))
        self.nis_gain = 1.0 - math.exp(-float(sample_period) / float(get("innovation_window")))
        self.inflation = float(get("polish_inflation"))
        self.unknown_force_std = float(get("unknown_force_std"))
        self.constant_forces = bool(get("polish_constant_forces"))
        self.ekf = HarmonicPlantEKF(
            model,
            sample_period,
            self.sigma,
            get("algebraic_ekf_omega_walk"),
            get("algebraic_ekf_force_walk"),
            get("algebraic_ekf_accel_noise"),
            get("algebraic_ekf_bias_walk"),
            get("algebraic_ekf_bias_std"),
            get("algebraic_ekf_x1_noise_factor"),
        )
        refit = float(get("refit_time"))
        self._refit_samples = int(round(refit / float(sample_period))) + 1 if refit > 0.0 else 0
        self._buffer_max = max(16, int(round(1.0 / float(sample_period))) + 1, self._refit_samples)
        self._buffer_min = max(16, int(round(0.1 / float(sample_period))))
        super().__init__(model, sample_period, params)

    def reset_state(self) -> None:
        super().reset_state()
        self._buf: list[tuple[float, float, float]] = []
        self._filtering = False
        self.polishes = 0
        self.polish_failures = 0
        self.rejections = 0
        self._u_last = 0.0
        self.handovers = 0
        self.nis = 0.0
        self.polish_rms = 0.0
        self.refits = 0
        self._refit_due = False  # the buffer keeps filling after the latch until the refit has run
        self._was_filtering = False  # the filter ran when the last change was detected
        self._stash = None  # (buffer, refit due) when the last change was detected, until it is judged

    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        known = applied is not None and math.isfinite(applied)
        if known:
            self._u_last = u = float(applied)
        else:  # not reported (a driver without the applied force, a lost field)
            u = self._u_last
        steps = 1 + max(0, self._missing(t))
        acquiring = self._acquiring
        if acquiring or self._refit_due:
            buf = self._buf
            for _ in range(steps - 1):  # lost samples: no positions, and the forces they reported are unknown
                buf.append((math.nan, math.nan, math.nan))
            buf.append((state.x1, state.x2, u if known else math.nan))
            if len(buf) > self._buffer_max:
                del buf[: len(buf) - self._buffer_max]
        if not acquiring and self._filtering:
            ekf = self.ekf
            for _ in range(steps - 1):  # across lost samples: the newest force held, as uncertain as it is
                ekf.predict(u, self.unknown_force_std)
            nis = ekf.step(u, state.x1, state.x2, 0.0 if known else self.unknown_force_std)
            if math.isfinite(nis):
                self.nis += self.nis_gain * (nis - self.nis)
            if not self.nis <= self.nis_limit:  # the model does not hold: model-free refinement from here on
                self.handovers += 1
                self._filtering = False
                self._omega_ls, self._rho = self.omega, 0.0  # (from the filter's last omega)
        super().update(t, state, applied)
        if acquiring and not self._acquiring:
            if self._gated_now and self._was_filtering:
                self._resume_filter(t)
            else:
                self._start_filter(t)
        elif self._acquiring and not acquiring:  # a change: identify afresh from this sample on
            self._was_filtering = self._filtering
            # kept until the re-acquisition is judged: a change the gate refuses resumes the filter, whose refit
            # still needs the samples since acquisition began
            self._stash = (self._buf, self._refit_due) if self._filtering else None
            self._filtering = False
            self._refit_due = False
            self._buf = [(state.x1, state.x2, u)]
        elif self._refit_due and (not self._filtering or len(self._buf) >= self._refit_samples):
            self._refit()
        if self._filtering:
            self._publish(t)

    def _fit_buffer(self, constant_forces: bool = False) -> PolishResult | None:
        """The polish on the buffered samples from the current omega (None: too few samples, or no fit)."""
        data = np.array(self._buf)
        present = np.isfinite(data[:, 0]) if len(data) else np.zeros(0, dtype=bool)
        first = int(np.argmax(present)) if present.any() else len(data)
        data, present = data[first:], present[first:]  # (the oldest kept sample may be a lost one)
        if len(data) < self._buffer_min:
            return None
        x1 = np.where(present, data[:, 0], 0.0)
        x2 = np.where(present, data[:, 1], 0.0)
        res = output_error_polish(
            self.model,
            self.h,
            x1,
            x2,
            data[1:, 2],
            self.omega,
            self.sigma,
            self.omega_min,
            self.omega_max,
            present=present,
            constant_forces=constant_forces,
        )
        if res is None or not self.omega_min <= res.omega <= self.omega_max:
            return None
        return res

    def _refit(self) -> None:
        """The polish again on the grown buffer (``refit_time``); if the model holds, the filter's mean moves to it.

        Up to about 1 s, while the loop still moves x1 across many counts, both positions' quantization is
        close to white (bench/encoder_bound.py), and the fit on all the samples is near the bound; the filter,
        which weighs x1 as a bias (``algebraic_ekf_x1_noise_factor``) and forgets through its random walks, is not. Only
        the mean is replaced (the state and omega at the newest sample, and with ``polish_constant_forces`` the
        constant forces d1, d2 the fit had: its state holds only with them): the filter keeps its covariance,
        which holds the same samples' information. Restarting it from the fit's covariance instead lost that
        structure (uncontrolled plant, encoders: omega at 5 s 4.1e-6 against 4.2e-7). The constant forces are what
        makes the refit hold on a real encoder: with its count grid at a random offset against the rest position
        the positions carry a constant error of up to half a count, and a fit without them was 22x the bound at
        1 s (closed loop, bench/encoder_bound.py --grid random, development seed 1), with them 1.3x."""
        self._refit_due = False
        res = self._fit_buffer(self.constant_forces) if self._filtering else None
        self._buf = []
        if res is None or res.rms > self.gate * self.sigma:
            return
        self.refits += 1
        self.polish_rms = res.rms
        self.ekf.move_mean(res.state, res.omega, res.forces)

    def _resume_filter(self, t: float) -> None:
        """A re-acquisition the confidence gate refused (no change after all): the filter, stopped at the detection,
        takes the samples buffered since then and runs on as before (no new polish on those few samples: at F0 =
        0.5 N with encoders, 0.15 s of them moved omega from 12.0 to 14.9 rad/s)."""
        ekf, u = self.ekf, self._u_last
        since = self._buf
        for x1, x2, f in since[1:]:  # (the first is the detection's sample, which the filter had)
            if not math.isfinite(x1):
                ekf.predict(u, self.unknown_force_std)
                continue
            known = math.isfinite(f)
            u = f if known else u
            ekf.step(u, x1, x2, 0.0 if known else self.unknown_force_std)
        self._buf, self._refit_due = [], False
        if self._stash is not None and self._stash[1]:  # the refit still due: on every sample since acquisition
            # (the stash ends with the detection's sample, the first of the buffer since)
            older, _ = self._stash
            self._buf, self._refit_due = (older + since[1:])[-self._buffer_max :], True
        self._stash = None
        self._filtering = True
        self._publish(t)

    def _start_filter(self, t: float) -> None:
        self._stash = None
        res = self._fit_buffer()
        # a refit later only if this one had less than refit_time of samples (the buffer keeps filling until then)
        self._refit_due = self._refit_samples > len(self._buf)
        if res is None:
            self.polish_failures += 1
        else:
            self.polish_rms = res.rms
            if res.rms > self.gate * self.sigma:  # the model does not explain the positions: refine without it
                self.rejections += 1
                res = None
        if res is None:
            self._refit_due = False
            self._buf = []
            return
        if not self._refit_due:
            self._buf = []
        self.nis = 2.0
        self.polishes += 1
        self.ekf.start(res.state, res.omega, self.inflation * res.covariance, res.forces)
        self._filtering = True
        self._publish(t)

    def _publish(self, t: float) -> None:
        z = self.ekf.z
        w = abs(float(z[6]))
        if not (self.ekf.finite and self.omega_min <= w <= self.omega_max):
            self._filtering = False  # diverged: acquire afresh (the last estimate is withdrawn)
            self.estimate = None
            self.valid = False
            self._change(t)
            return
        self.omega = w
        self.constant = float(z[7])  # (the filter's constant force on m1: what a re-acquisition takes off phi)
        if self._k % self.stride and self.estimate is not None:
            return  # (the harmonic is refreshed every tracker_stride samples: it extrapolates in between)
        est = HarmonicEstimate(w, float(z[5]), float(z[4]), t)
        self.amplitude, self.phase = est.amplitude, est.phase
        if est.amplitude >= self.min_amplitude:
            self.estimate = est
        self.valid = est.amplitude >= self.min_amplitude
        self.stage = TRACKING

    def _refine(self, t: float, local_eq) -> None:
        if not self._filtering:
            super()._refine(t, local_eq)

    @property
    def counters(self) -> dict[str, int]:
        return {
            **super().counters,
            "polishes": self.polishes,
            "polish_failures": self.polish_failures,
            "model_rejections": self.rejections,
            "filter_handovers": self.handovers,
            "refits": self.refits,
        }

    def restart(self) -> None:
        self._filtering = False
        self._refit_due = False
        self._buf = []
        self._stash = None
        super().restart()
