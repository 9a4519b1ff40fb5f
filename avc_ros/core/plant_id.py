"""Identification of the 2-DOF plant of eq. (8) from its measured positions and the applied force (``avc
identify-plant``).

The model is eq. (8) with the viscous dampers and the Coulomb friction of the simulated plant
(:class:`avc_ros.core.plant.TwoDofPlant`), f = 0 (no disturbance during identification)::

    m1 x1'' + c1 x1' + k1 x1 + k1p x1^3 - k2 r - k2p r^3 - c2 r' + F1 tanh(x1'/v_c) = 0
    m2 x2'' + c2 r' + k2 r + k2p r^3 + F2 tanh(x2'/v_c) = u,         r = x2 - x1

and theta = (m1, m2, k1, k2, k1p, k2p, c1, c2, F1 = coulomb1, F2 = coulomb2) in SI units.

**Stage 1, algebraic** (:func:`algebraic_estimate`): section 2's identifier (eqs. 2-7) extended to both
equations of (8). The chapter's rows of A(t) are the equation weighted by (t - t0)^n and integrated N times,
I_N[(t - t0)^n (.)], which is the integral of (.) against the kernel (t - sigma)^(N-1) (sigma - t0)^n /
(N - 1)!. With n = N - 1 = 3 that kernel K and its first two derivatives vanish at both ends of the window
[t0, t], so that integration by parts moves every derivative from the measured signals to K:
I[K x''] = I[K'' x], I[K x'] = -I[K' x] (the unknown initial conditions drop out, as in eq. 3). Each window
gives one linear equation in theta per cart, eq. (6); the equations of many windows (starting times t0
sliding along the record) are solved in least squares, the absorber's first (its right-hand side is
I[K u]), then the primary's (the coupling terms known); a run of up to :data:`GAP_FILL` lost samples is
interpolated (:func:`fill_gaps`), a window with a longer one left out. The only other use of the measurement is the sign
of each cart's velocity for the Coulomb term (the sign of a position change over +-10 samples, 0 where the
change is below 10 um).

**Stage 2, output error** (:func:`refine`): the model is simulated with the recorded force (zero-order
hold, classical RK4 per sample period as the simulated plant) from an initial state that is estimated
too, and theta minimises the sum of squared position errors of both carts over the whole record
(Levenberg-Marquardt, scipy.optimize.least_squares, from stage 1's theta).

**Standard errors** from the Fisher information of the output-error fit: cov = s^2 (J^T J)^-1 with J the
Jacobian of the position residuals at the optimum and s^2 their variance (residuals taken as white). For a
force independent of the sensor's noise (open loop) they match the spread over noise seeds (ratios 0.89-1.14,
20 seeds); the excitation's brake feeds the measured positions back into the force, and the standard errors
then over-state the spread (ratios 0.64-1.04: conservative). The ECP's encoder error is not white where a
cart moves slowly; there the errors may be larger than stated (bench/identify_bench.py prints |error| / std).

**Refusal** (:func:`identifiability`): a parameter whose standard error exceeds :data:`REFUSE` is not
identified by the record (too little travel for a cubic spring, too little motion for a friction); a force
at the actuator's limit for more than 2 % of the samples means the applied force is not known
(:func:`check_record`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .compiled import kernel
from .plant import COULOMB_VELOCITY

NAMES = ("m1", "m2", "k1", "k2", "k1p", "k2p", "c1", "c2", "coulomb1", "coulomb2")
UNITS = dict(m1="kg", m2="kg", k1="N/m", k2="N/m", k1p="N/m^3", k2p="N/m^3", c1="N s/m", c2="N s/m")
UNITS.update(coulomb1="N", coulomb2="N")

#: A parameter is refused when its standard error exceeds this: a fraction of its value (relative) or an
#: absolute bound (the damping and friction may be 0).
REFUSE = dict(m1=("rel", 0.1), m2=("rel", 0.1), k1=("rel", 0.1), k2=("rel", 0.1), k1p=("rel", 0.5))
REFUSE.update(k2p=("rel", 0.5), c1=("abs", 0.5), c2=("abs", 0.5), coulomb1=("abs", 0.5), coulomb2=("abs", 0.5))

#: Kernel power n (= N - 1) and window (s) and stride (s) of the algebraic stage.
ALG_POWER = 3
ALG_WINDOW = 1.5
ALG_STRIDE = 0.25
#: Samples: a run of lost samples this short is interpolated (a cubic spline) for the algebraic stage (the
#: output-error fit leaves every lost sample out).
GAP_FILL = 10


class IdentificationError(Exception):
    """The record cannot identify the plant (one line saying which parameter or which condition)."""


@dataclass
class Record:
    """Uniformly sampled data: positions x1, x2 (m) at t_k = t0 + k h (NaN where a sample is missing) and the
    force u_k (N) held over [t_k, t_k+1] (finite everywhere but the last)."""

    h: float
    x1: np.ndarray
    x2: np.ndarray
    u: np.ndarray
    t0: float = 0.0

    @property
    def seconds(self) -> float:
        return (len(self.x1) - 1) * self.h


@dataclass
class Identification:
    """theta and its standard errors (dicts by :data:`NAMES`; theta within the schema's ranges,
    :func:`physical`), the fit's residual rms (m), and the simulated positions of the identified model (for
    the figure)."""

    values: dict[str, float]
    std: dict[str, float]
    residual_rms: float
    algebraic: dict[str, float]
    initial_state: tuple[float, float, float, float]
    x1_model: np.ndarray = field(repr=False)
    x2_model: np.ndarray = field(repr=False)
    evaluations: int = 0


# -- the model's simulation --------------------------------------------------------------------------------------


@kernel
def _acc(p, x1, v1, x2, v2, u, vc):
    r = x2 - x1
    coupling = p[3] * r + p[5] * r * r * r + p[7] * (v2 - v1)
    a1 = coupling - p[2] * x1 - p[4] * x1 * x1 * x1 - p[6] * v1
    a2 = u - coupling
    if p[8] != 0.0:
        a1 -= p[8] * math.tanh(v1 / vc)
    if p[9] != 0.0:
        a2 -= p[9] * math.tanh(v2 / vc)
    return a1 / p[0], a2 / p[1]


@kernel
def _simulate(p, state, u, h, vc, out):
    """Positions at every sample of the model theta = p[:10] from ``state`` under the held forces ``u``: the
    arithmetic of :meth:`avc_ros.core.plant.TwoDofPlant.step` with one substep."""
    x1, v1, x2, v2 = state[0], state[1], state[2], state[3]
    hd = 0.5 * h
    n = out.shape[0]
    for k in range(n):
        out[k, 0] = x1
        out[k, 1] = x2
        if k == n - 1:
            break
        f = u[k]
        a1, b1 = _acc(p, x1, v1, x2, v2, f, vc)
        w1, w2 = v1 + hd * a1, v2 + hd * b1
        a2, b2 = _acc(p, x1 + hd * v1, w1, x2 + hd * v2, w2, f, vc)
        y1, y2 = v1 + hd * a2, v2 + hd * b2
        a3, b3 = _acc(p, x1 + hd * w1, y1, x2 + hd * w2, y2, f, vc)
        z1, z2 = v1 + h * a3, v2 + h * b3
        a4, b4 = _acc(p, x1 + h * y1, z1, x2 + h * y2, z2, f, vc)
        x1 += h / 6.0 * (v1 + 2.0 * w1 + 2.0 * y1 + z1)
        x2 += h / 6.0 * (v2 + 2.0 * w2 + 2.0 * y2 + z2)
        v1 += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        v2 += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)


def simulate(theta, state, u: np.ndarray, h: float) -> np.ndarray:
    """(n, 2) positions x1, x2 (m) of the model ``theta`` (the 10 values of :data:`NAMES`) from ``state`` (x1,
    v1, x2, v2) under the forces ``u`` (N, held over each sample period h s)."""
    out = np.empty((len(u), 2))
    _simulate(
        np.asarray(theta, dtype=float), np.asarray(state, dtype=float), np.nan_to_num(u), float(h),
        COULOMB_VELOCITY, out,
    )  # fmt: skip
    return out


# -- stage 1: the algebraic identifier ---------------------------------------------------------------------------


def _kernel_weights(m: int, h: float, n: int = ALG_POWER):
    """Quadrature weights over a window of m samples (m - 1 periods) for I[K y], I[K' y], I[K'' y] of sampled
    smooth y (trapezoidal rule: K vanishes to order n at both ends, so the rule is of high order), and
    I[K u] of a force held over each period (exact: the antiderivative of K)."""
    T = (m - 1) * h
    tau = np.arange(m) * h
    poly = np.polynomial.Polynomial([0.0, 1.0]) ** n * np.polynomial.Polynomial([T, -1.0]) ** n
    poly = poly / (T / 2.0) ** (2 * n)  # K peaks at 1 in the middle of the window
    trap = np.full(m, h)
    trap[0] = trap[-1] = 0.5 * h
    k0, k1, k2 = poly(tau) * trap, poly.deriv(1)(tau) * trap, poly.deriv(2)(tau) * trap
    anti = poly.integ()(tau)
    held = np.zeros(m)
    held[:-1] = np.diff(anti)
    return k0, k1, k2, held


def fill_gaps(x: np.ndarray, longest: int = GAP_FILL) -> np.ndarray:
    """``x`` with runs of at most ``longest`` missing samples (NaN, a lost packet) interpolated by the cubic
    spline through the present samples (error O(h^4), where a straight line's h^2 x'' / 8 reaches 1.2 um, a
    quarter of the ECP's encoder step, in the excitation run); longer runs stay NaN."""
    from scipy.interpolate import CubicSpline

    x = np.array(x, dtype=float)
    bad = ~np.isfinite(x)
    if not bad.any() or bad.sum() > len(x) - 4:
        return x
    idx = np.arange(len(x))
    filled = x.copy()
    filled[bad] = CubicSpline(idx[~bad], x[~bad])(idx[bad])
    # the length of the run each missing sample belongs to
    edges = np.diff(np.concatenate(([0], bad.astype(np.int8), [0])))
    starts, ends = np.where(edges == 1)[0], np.where(edges == -1)[0]
    for a, b in zip(starts, ends, strict=True):
        if b - a <= longest and a > 0 and b < len(x):
            x[a:b] = filled[a:b]
    return x


def velocity_sign(x: np.ndarray, half: int = 10, threshold: float = 1e-5) -> np.ndarray:
    """sign(x') from the change of x over +-``half`` samples; 0 where the change is below ``threshold`` (m) or
    unknown."""
    s = np.zeros(len(x))
    d = x[2 * half :] - x[: -2 * half]
    s[half:-half] = np.where(np.abs(d) > threshold, np.sign(d), 0.0)
    return np.nan_to_num(s)


def algebraic_estimate(rec: Record, window: float = ALG_WINDOW, stride: float = ALG_STRIDE) -> dict[str, float]:
    """Stage 1 (see the module docstring): theta from windows of ``window`` s every ``stride`` s."""
    h = rec.h
    m = int(round(window / h)) + 1
    step = max(1, int(round(stride / h)))
    n = len(rec.x1)
    if n < m:
        raise IdentificationError(f"the record is {rec.seconds:.2f} s long; identification needs at least {window} s")
    k0, k1, k2, held = _kernel_weights(m, h)
    x1, x2, u = fill_gaps(rec.x1), fill_gaps(rec.x2), np.nan_to_num(rec.u)
    r = x2 - x1
    s1, s2 = velocity_sign(x1), velocity_sign(x2)
    rows1, rows2, rhs2 = [], [], []
    for a in range(0, n - m + 1, step):
        sl = slice(a, a + m)
        if not (np.all(np.isfinite(x1[sl])) and np.all(np.isfinite(x2[sl]))):
            continue  # a window with a gap longer than GAP_FILL is left out
        X1, X2, R = x1[sl], x2[sl], r[sl]
        rows2.append([k2 @ X2, -(k1 @ R), k0 @ R, k0 @ R**3, k0 @ s2[sl]])
        rhs2.append(held @ u[sl])
        rows1.append([k2 @ X1, -(k1 @ X1), k0 @ X1, k0 @ X1**3, k0 @ s1[sl], k0 @ R, k0 @ R**3, -(k1 @ R)])
    if len(rows2) < 8:
        raise IdentificationError(f"only {len(rows2)} complete windows of {window} s in the record; need 8")
    a2, b2 = np.array(rows2), np.array(rhs2)
    m2, c2, k2_, k2p, f2 = _lstsq(a2, b2)
    a1 = np.array(rows1)
    # m1 I[K''x1] + c1 I[-K'x1] + k1 I[K x1] + k1p I[K x1^3] + F1 I[K s1] = k2 I[K r] + k2p I[K r^3] + c2 I[-K' r]
    b1 = a1[:, 5] * k2_ + a1[:, 6] * k2p + a1[:, 7] * c2
    m1, c1, k1, k1p, f1 = _lstsq(a1[:, :5], b1)
    return dict(m1=m1, m2=m2, k1=k1, k2=k2_, k1p=k1p, k2p=k2p, c1=c1, c2=c2, coulomb1=f1, coulomb2=f2)


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares with the columns scaled to unit norm; a column of zeros gives 0."""
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0] = 1.0
    sol = np.linalg.lstsq(a / norms, b, rcond=None)[0]
    return sol / norms


# -- stage 2: output error ---------------------------------------------------------------------------------------


def _start(values: dict[str, float]) -> np.ndarray:
    """Stage 1's theta made physical where it is not (a non-positive mass or stiffness is not a model)."""
    out = []
    for name in NAMES:
        v = float(values[name])
        if name in ("m1", "m2", "k1", "k2") and not v > 0:
            raise IdentificationError(
                f"{name}: the algebraic stage found {v:.4g} {UNITS[name]}; the record does not excite the plant"
            )
        if name not in ("m1", "m2", "k1", "k2"):
            v = max(v, 0.0)
        out.append(v)
    return np.array(out)


def refine(rec: Record, start: dict[str, float], max_evaluations: int = 400):
    """Stage 2: (theta, initial state, scipy result) minimising the position errors of both carts."""
    from scipy.optimize import least_squares

    theta0 = _start(start)
    ok = np.isfinite(rec.x1) & np.isfinite(rec.x2)
    first = int(np.argmax(ok))
    state0 = np.array([rec.x1[first], 0.0, rec.x2[first], 0.0])
    u = np.nan_to_num(rec.u)
    meas = np.column_stack((rec.x1, rec.x2))[ok]
    # the optimiser works on theta / typical size (the cubic springs, dampers and friction around 1)
    size = np.abs(theta0)
    for i, name in enumerate(NAMES):
        floor = dict(k1p=10.0, k2p=10.0, c1=1.0, c2=1.0, coulomb1=1.0, coulomb2=1.0).get(name, 0.0)
        size[i] = max(size[i], floor)
    vel = max(np.nanmax(np.abs(np.diff(rec.x2))) / rec.h, 1e-3)
    pos = max(np.nanmax(np.abs(rec.x2)), 1e-3)
    scale = np.concatenate((size, [pos, vel, pos, vel]))

    def residual(z):
        p = z * scale
        sim = simulate(p[:10], p[10:], u, rec.h)[ok]
        return (sim - meas).ravel()

    z0 = np.concatenate((theta0, state0)) / scale
    res = least_squares(residual, z0, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=max_evaluations)
    p = res.x * scale
    return p[:10], p[10:], res, scale


def standard_errors(res, scale: np.ndarray, n_params: int = 10) -> tuple[np.ndarray, float]:
    """(std of theta from the Fisher information, residual rms m) of an output-error result."""
    r = res.fun
    dof = max(1, len(r) - len(res.x))
    s2 = float(r @ r) / dof
    jac = res.jac / scale  # d residual / d p, p = z * scale
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(len(res.x), math.inf)
    return std[:n_params], math.sqrt(float(r @ r) / len(r))


def identifiability(values: dict[str, float], std: dict[str, float]) -> list[str]:
    """The parameters the record does not identify (:data:`REFUSE`), each as 'NAME: why'."""
    out = []
    for name in NAMES:
        kind, bound = REFUSE[name]
        v, s = values[name], std[name]
        if not math.isfinite(s) or not math.isfinite(v):
            out.append(f"{name}: no standard error (the record does not excite it)")
        elif kind == "rel" and s > bound * max(abs(v), 1e-12):
            out.append(f"{name}: {v:.4g} +- {s:.2g} {UNITS[name]}, standard error above {bound:.0%} of the value")
        elif kind == "abs" and s > bound:
            out.append(f"{name}: {v:.4g} +- {s:.2g} {UNITS[name]}, standard error above {bound} {UNITS[name]}")
    return out


def physical(values: dict[str, float], std: dict[str, float]) -> dict[str, float]:
    """The identified values within the parameter schema's ranges: a damping, a friction or k1p below 0 by
    less than 3 standard errors (rounding, noise) becomes 0; by more, or k2p <= 0 (the flatness law divides by
    it), is refused with :class:`IdentificationError`."""
    out = dict(values)
    for name in ("c1", "c2", "coulomb1", "coulomb2", "k1p"):
        v = out[name]
        if v < 0:
            if v < -3.0 * std[name] and v < -1e-9:
                raise IdentificationError(
                    f"{name}: identified {v:.4g} +- {std[name]:.2g} {UNITS[name]}, significantly below 0: the "
                    "model of eq. (8) does not fit this plant"
                )
            out[name] = 0.0
    if not out["k2p"] > 0:
        raise IdentificationError(
            f"k2p: identified {out['k2p']:.4g} +- {std['k2p']:.2g} N/m^3; the controller's law needs k2p > 0"
        )
    return out


def check_record(rec: Record, force_limit: float | None = None) -> None:
    """Refuse a record that cannot identify the plant, before fitting: too short, a saturated force."""
    ok = np.isfinite(rec.x1) & np.isfinite(rec.x2)
    if ok.sum() < 0.9 * len(ok):
        raise IdentificationError(f"{int((~ok).sum())} of {len(ok)} samples are missing (more than 10 %)")
    if force_limit:
        sat = np.abs(np.nan_to_num(rec.u[:-1])) >= 0.999 * force_limit
        if sat.mean() > 0.02:
            raise IdentificationError(
                f"the applied force is at the force limit {force_limit} N in {sat.mean():.0%} of the samples "
                "(saturated: the actuator's force is not known there); lower excitation_max_force"
            )
    travel = min(np.nanmax(rec.x1) - np.nanmin(rec.x1), np.nanmax(rec.x2) - np.nanmin(rec.x2))
    if not travel > 1e-4:
        raise IdentificationError(
            f"the carts moved {travel * 1e3:.3f} mm (less than 0.1 mm): too little travel to identify the plant"
        )


def identify(rec: Record, force_limit: float | None = None) -> Identification:
    """Both stages on a record; raises :class:`IdentificationError` naming what the record cannot identify
    (:func:`check_record`, :func:`identifiability`, :func:`physical`)."""
    check_record(rec, force_limit)
    alg = algebraic_estimate(rec)
    theta, state, res, scale = refine(rec, alg)
    std, rms = standard_errors(res, scale)
    values = dict(zip(NAMES, (float(v) for v in theta), strict=True))
    stds = dict(zip(NAMES, (float(v) for v in std), strict=True))
    refused = identifiability(values, stds)
    if refused:
        raise IdentificationError("; ".join(refused))
    values = physical(values, stds)
    sim = simulate(theta, state, np.nan_to_num(rec.u), rec.h)
    return Identification(values, stds, rms, alg, tuple(float(v) for v in state), sim[:, 0], sim[:, 1], res.nfev)
