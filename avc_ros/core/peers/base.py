"""What the peer estimators share: the signal they work on, the amplitude/phase fit, the never-NaN guard.

A peer sees what a real ECP gives: the two positions x1, x2 (m) and the force
the actuator applied (N). Velocities, if the state carries them, are ignored.

The signal (``peer_signal``)
----------------------------
``disturbance`` (default)
    The disturbance reconstructed from the model, eq. (14): f = m1 x1'' + phi(x1, x2).
    x1'' is not differenced (an encoder count differenced twice at h = 0.884 ms
    is 56 N): both sides go through the same state-variable filter
    F(s) = w^3 / (s + w)^3 (Young's SVF), so the signal is
    F(s) f = m1 [s^2 F(s)] x1 + F(s) phi, with every operator proper. F is
    linear and time-invariant, so the frequency of f is untouched; its gain and
    phase at omega are divided out of the reported amplitude and phase. The
    filter is discretised exactly for inputs linear between samples
    (first-order hold). Its transient (unknown initial filter state) decays
    like exp(-w t); w = ``peer_reconstruction_bandwidth``.
``x1``
    The primary position itself. It carries the plant's free modes (8.0 and
    12.5 rad/s for Table 1, undamped) next to the forced response, so a
    single-sinusoid method is biased on it; offered because it is what such
    methods are usually fed.

Amplitude and phase
-------------------
Methods that estimate omega only (ANF, RLS, sliding DFT) get F0 and the phase
from a two-parameter recursive least-squares fit of s_k = a sin(theta_k) +
b cos(theta_k), theta the integral of the current omega estimate, with
exponential forgetting of memory ``peer_fit_memory`` (s).

Latching
--------
These methods track continuously. The status's ``latched`` estimate (what a
controller feeds forward) is the current one from ``peer_settle_time`` after
the first sample on, as long as omega lies in [``peer_omega_min``, ``peer_omega_max``];
``valid`` says the method's own validity test passed on this sample. A
non-finite internal value resets the method (counted as a restart).
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from ..estimator import LOCKED, TRACKING, WAITING, Estimator, EstimatorStatus, HarmonicEstimate
from ..linsys import discretize, foh_input_matrix
from ..params import Param
from ..plant import TwoDofParameters, spring_force_phi
from ..state import CartState

SIGNALS = ("disturbance", "x1")

COMMON_PARAMS: dict[str, Param] = {
    "peer_signal": Param("disturbance", "signal the method works on: eq. (14) reconstruction or x1", "", SIGNALS),
    "peer_reconstruction_bandwidth": Param(60.0, "w of the SVF w^3/(s+w)^3 of the reconstruction (rad/s)", "positive"),
    "peer_omega_initial": Param(10.0, "initial guess of omega (rad/s); the true one is not known", "positive"),
    "peer_omega_min": Param(1.0, "smallest omega the method reports (rad/s)", "positive"),
    "peer_omega_max": Param(100.0, "largest omega the method reports (rad/s)", "positive"),
    "peer_settle_time": Param(0.2, "the estimate is fed forward from this long after the first sample (s)", "positive"),
    "peer_fit_memory": Param(0.2, "memory of the amplitude/phase fit (s)", "positive"),
}


def _foh_matrices(w: float, h: float):
    """Phi, Gamma0, Gamma1 of x' = A x + B u for w^3/(s+w)^3, u linear on each sample (first-order hold):
    x_{k+1} = Phi x_k + Gamma0 u_k + Gamma1 (u_{k+1} - u_k) (:mod:`avc_ros.core.linsys`, exact)."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-(w**3), -3.0 * w**2, -3.0 * w]])
    b = np.array([0.0, 0.0, w**3])
    phi, gamma0, _ = discretize(a, b, h)
    return phi, gamma0, foh_input_matrix(a, b, h)


class StateVariableFilter:
    """The SVF w^3/(s+w)^3 on one input; ``step(u)`` returns (y, y', y'') after the new sample."""

    def __init__(self, w: float, h: float):
        phi, g0, g1 = _foh_matrices(w, h)
        self._phi = [[float(v) for v in row] for row in phi]
        self._g0 = [float(v) for v in g0]
        self._g1 = [float(v) for v in g1]
        self.reset()

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0]
        self._u = None

    def step(self, u: float) -> list[float]:
        if self._u is None:  # the first sample: the filter starts at rest with this input held before it
            self._u = u
            return self.x
        p, g0, g1, x = self._phi, self._g0, self._g1, self.x
        du = u - self._u
        u0 = self._u
        self.x = [
            p[0][0] * x[0] + p[0][1] * x[1] + p[0][2] * x[2] + g0[0] * u0 + g1[0] * du,
            p[1][0] * x[0] + p[1][1] * x[1] + p[1][2] * x[2] + g0[1] * u0 + g1[1] * du,
            p[2][0] * x[0] + p[2][1] * x[1] + p[2][2] * x[2] + g0[2] * u0 + g1[2] * du,
        ]
        self._u = u
        return self.x


class DisturbanceReconstruction:
    """F(s) f from positions: m1 [s^2 F] x1 + F phi(x1, x2), eq. (14) through the SVF; gain(omega) = F(j omega)."""

    def __init__(self, model: TwoDofParameters, w: float, h: float):
        self.model = model
        self.w = float(w)
        self._fx = StateVariableFilter(w, h)
        self._fphi = StateVariableFilter(w, h)

    def reset(self) -> None:
        self._fx.reset()
        self._fphi.reset()

    def step(self, x1: float, x2: float) -> float:
        y = self._fx.step(x1)
        z = self._fphi.step(spring_force_phi(self.model, x1, x2))
        return self.model.m1 * y[2] + z[0]

    def gain(self, omega: float) -> complex:
        return (self.w / complex(self.w, omega)) ** 3


class HarmonicFit:
    """s_k ~ a sin(theta_k) + b cos(theta_k) by RLS with forgetting lam (2 parameters, plain floats)."""

    def __init__(self, lam: float):
        self.lam = lam
        self.reset()

    def reset(self) -> None:
        self.a = self.b = 0.0
        self.p11, self.p12, self.p22 = 1e4, 0.0, 1e4

    def update(self, theta: float, y: float) -> None:
        s, c = math.sin(theta), math.cos(theta)
        p11, p12, p22, lam = self.p11, self.p12, self.p22, self.lam
        k1 = p11 * s + p12 * c
        k2 = p12 * s + p22 * c
        den = lam + s * k1 + c * k2
        k1 /= den
        k2 /= den
        e = y - self.a * s - self.b * c
        self.a += k1 * e
        self.b += k2 * e
        self.p11 = (p11 - k1 * (s * p11 + c * p12)) / lam
        self.p12 = (p12 - k1 * (s * p12 + c * p22)) / lam
        self.p22 = (p22 - k2 * (s * p12 + c * p22)) / lam


def receptance(p: TwoDofParameters, omega: float) -> complex:
    """x1 / f at omega for the linearised uncontrolled plant (m/N), to express an x1 fit as a force."""
    w2 = omega * omega
    z11 = complex(p.k1 + p.k2 - p.m1 * w2, omega * (p.c1 + p.c2))
    z22 = complex(p.k2 - p.m2 * w2, omega * p.c2)
    z12 = complex(-p.k2, -omega * p.c2)
    det = z11 * z22 - z12 * z12
    return z22 / det if det != 0 else complex(1.0, 0.0)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class PeerEstimator(Estimator):
    """Base of the peers: signal, omega -> amplitude/phase fit, latching and the NaN guard.

    A subclass implements ``_reset_method()`` and ``_step(t, y, state, applied) -> (omega, valid)``;
    methods with their own amplitude estimate override ``_harmonic(t)``.
    """

    uses_fit = True

    def __init__(self, model: TwoDofParameters, sample_period: float, params: dict):
        super().__init__(model, sample_period, params)
        self.signal = params["peer_signal"]
        if self.signal not in SIGNALS:
            raise ValueError(f"peer_signal {self.signal!r}: choose one of {', '.join(SIGNALS)}")
        self.omega_initial = float(params["peer_omega_initial"])
        self.omega_min = float(params["peer_omega_min"])
        self.omega_max = float(params["peer_omega_max"])
        self.settle_time = float(params["peer_settle_time"])
        self.recon = DisturbanceReconstruction(model, params["peer_reconstruction_bandwidth"], self.h)
        self.fit = HarmonicFit(1.0 - self.h / float(params["peer_fit_memory"]))
        self.restarts = 0
        self.resets = 0
        self._start()

    def _start(self, keep_signal: bool = False) -> None:
        """A fresh start of the method and the fit; ``keep_signal``: the disturbance reconstruction goes on (a
        requested restart with the plant in motion: reset, its filter started from rest while the carts were
        not and the transient drew the notch away, to 96 rad/s for a 12 rad/s disturbance)."""
        if not keep_signal:
            self.recon.reset()
        self.fit.reset()
        self.omega = self.omega_initial
        self.valid = False
        self._theta = 0.0
        self._t_first = None
        self._t = 0.0
        self._latched: HarmonicEstimate | None = None
        self._restart_requested = False
        self._reset_method()

    # -- for subclasses -------------------------------------------------------------------
    def _reset_method(self) -> None:
        raise NotImplementedError

    def _step(self, t: float, y: float, state: CartState, applied: float | None) -> tuple[float, bool]:
        raise NotImplementedError

    def _harmonic(self, t: float) -> HarmonicEstimate:
        """The disturbance estimate at t from the fit: (a, b) of the signal, divided by the signal's gain."""
        c = complex(self.fit.a, self.fit.b) * cmath.exp(1j * self._theta)
        c /= self.recon.gain(self.omega) if self.signal == "disturbance" else receptance(self.model, self.omega)
        return HarmonicEstimate(self.omega, c.real, c.imag, t)

    # -- the interface --------------------------------------------------------------------
    def update(self, t: float, state: CartState, applied: float | None = None) -> None:
        if self._restart_requested:
            self.restarts += 1
            self._start(keep_signal=True)
        if self._t_first is None:
            self._t_first = t
        elif t > self._t:
            self._theta = math.remainder(self._theta + self.omega * (t - self._t), 2.0 * math.pi)
        self._t = t
        y = self.recon.step(state.x1, state.x2) if self.signal == "disturbance" else state.x1
        omega, valid = self._step(t, y, state, applied)
        if not _finite(omega, y):
            self.resets += 1
            self.restarts += 1
            self._start()
            return
        self.omega = min(max(omega, self.omega_min), self.omega_max)
        self.valid = bool(valid) and self.omega_min <= omega <= self.omega_max
        if self.uses_fit:
            self.fit.update(self._theta, y)
            if not _finite(self.fit.a, self.fit.b, self.fit.p11, self.fit.p22):
                self.fit.reset()
        if t - self._t_first >= self.settle_time - 0.5 * self.h and self.valid:
            est = self._harmonic(t)
            if _finite(est.a, est.b):
                self._latched = est

    def status(self) -> EstimatorStatus:
        est = self._latched
        if est is None:
            return EstimatorStatus(
                self.omega, 0.0, 0.0, self.valid, WAITING if self._t_first is None else TRACKING, None, self.restarts
            )
        h = self._harmonic(self._t) if self.valid else est
        amp, ph = (h.amplitude, h.phase) if _finite(h.a, h.b) else (est.amplitude, est.phase)
        return EstimatorStatus(self.omega, amp, ph, self.valid, LOCKED if self.valid else TRACKING, est, self.restarts)

    def restart(self) -> None:
        self._restart_requested = True

    @property
    def counters(self) -> dict[str, int]:
        return {"restarts": self.restarts, "nonfinite_resets": self.resets}
