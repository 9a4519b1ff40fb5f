"""Plant models of the chapter, integrated with a zero-order hold on the control force.

All quantities are SI: positions in m, velocities in m/s, forces in N, masses
in kg, linear stiffness in N/m, cubic stiffness in N/m^3, damping in N s/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import compiled
from .compiled import lazy_kernel
from .params import Param
from .state import CartState


@dataclass(frozen=True)
class TwoDofParameters:
    """Primary mass plus active absorber, eq. (8); defaults are Table 1.

    ``c1`` damps the primary mass against ground and ``c2`` the relative motion
    of the absorber. The chapter designs with c1 ~ 0 and c2 = 0 (the defaults);
    a simulated plant may add them to test robustness. ``coulomb1`` and ``coulomb2``
    (N) are the Coulomb friction of each cart on its slide (:func:`coulomb_force`,
    against the cart's own velocity), 0 by default.
    """

    m1: float = 10.0
    m2: float = 2.0
    k1: float = 1000.0
    k2: float = 200.0
    k1p: float = 100.0
    k2p: float = 50.0
    c1: float = 0.0
    c2: float = 0.0
    coulomb1: float = 0.0
    coulomb2: float = 0.0


#: m/s: the velocity scale of the smooth Coulomb friction model, F tanh(v / COULOMB_VELOCITY) (see
#: :func:`coulomb_force`).
COULOMB_VELOCITY = 1e-3


def coulomb_force(amplitude: float, v: float) -> float:
    """Coulomb (dry) friction of a cart on its slide (N): ``amplitude * tanh(v / COULOMB_VELOCITY)``.

    A smooth model of the friction the chapter names (section 2.2: "Coulomb friction on the slides"): the
    force opposes the cart's velocity v (m/s, against the ground) with the magnitude ``amplitude`` (N) once
    |v| is a few mm/s, and goes through zero continuously, so that the fixed-step RK4 of :class:`TwoDofPlant`
    stays accurate: its slope amplitude / (m COULOMB_VELOCITY) is within RK4's stability for the sample
    periods and masses of the ECP (h amplitude / (m COULOMB_VELOCITY) = 0.95 for 1.5 N, 1.4 kg,
    h = 0.000884 s; RK4 is stable to 2.78). It has no stiction: a cart at rest under a net force below
    ``amplitude`` creeps at |v| < ~1 mm/s instead of sticking.
    """
    return amplitude * math.tanh(v / COULOMB_VELOCITY)


def spring_force_phi(p: TwoDofParameters, x1: float, x2: float) -> float:
    """``phi`` of eq. (14): spring forces on the primary mass, so that m1*x1'' + phi = f.

    phi = k1*x1 + k1p*x1^3 - k2*(x2 - x1) - k2p*(x2 - x1)^3
    (the chapter prints k2p^3 in the last term; it is k2p).
    """
    r = x2 - x1
    return p.k1 * x1 + p.k1p * x1 * x1 * x1 - p.k2 * r - p.k2p * r * r * r


def spring_force_phi_rate(p: TwoDofParameters, x1: float, x2: float, v1: float, v2: float) -> float:
    """Time derivative of ``phi`` (listed under eq. 18).

    dphi/dt = k1*v1 + 3*k1p*x1^2*v1 - (k2 + 3*k2p*(x2 - x1)^2)*(v2 - v1)
    """
    r = x2 - x1
    return p.k1 * v1 + 3.0 * p.k1p * x1 * x1 * v1 - (p.k2 + 3.0 * p.k2p * r * r) * (v2 - v1)


@dataclass(frozen=True)
class HarmonicDisturbance:
    """f(t) = F0 sin(omega t + phase) in N (the chapter has phase = 0)."""

    amplitude: float = 2.0
    omega: float = 12.0
    phase: float = 0.0

    def force(self, t: float) -> float:
        return self.amplitude * math.sin(self.omega * t + self.phase)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """f, f', f'' at time t."""
        s = math.sin(self.omega * t + self.phase)
        c = math.cos(self.omega * t + self.phase)
        a, w = self.amplitude, self.omega
        return a * s, a * w * c, -a * w * w * s

    def true_omega(self, t: float) -> float:
        """Instantaneous frequency (rad/s) at time t: constant here."""
        return self.omega

    def true_amplitude(self, t: float) -> float:
        """Amplitude F0 (N) at time t: constant here."""
        return self.amplitude

    @property
    def change_time(self) -> float | None:
        """Time (s) at which the disturbance changes, or None for a stationary one."""
        return None


PROFILES = ("constant", "step", "chirp")

#: Plant-side parameters of a time-varying disturbance (plant_node section), for the lead to merge into the
#: schema; :func:`avc_ros.core.scenario.build_disturbance` reads them with these defaults.
DISTURBANCE_PARAMS: dict[str, Param] = {
    "disturbance_profile": Param(
        "constant",
        "constant | step (frequency and amplitude jump at disturbance_change_time, phase-continuous) | "
        "chirp (frequency and amplitude linear from t = 0 to disturbance_change_time, then constant)",
        "",
        PROFILES,
    ),
    "disturbance_change_time": Param(12.0, "s: when a step happens, or when a chirp ends", "positive"),
    "disturbance_frequency_final": Param(
        -1.0, "rad/s, frequency after the step / at the chirp's end; < 0 = disturbance_frequency"
    ),
    "disturbance_amplitude_final": Param(
        -1.0, "N, amplitude after the step / at the chirp's end; < 0 = disturbance_amplitude"
    ),
    "disturbance_second_amplitude": Param(
        0.0, "N, amplitude of a second harmonic added to the first (the honest failure case); 0 = none"
    ),
    "disturbance_second_frequency": Param(0.0, "rad/s, frequency of the second harmonic", "nonnegative"),
    "disturbance_second_phase": Param(0.0, "rad, phase of the second harmonic at t = 0"),
}


#: The simulated bench beyond the model: the disturbance, the sensor and the integration. Its parameters belong
#: to whatever simulates the plant: the ``sim`` driver (they are its ``PARAMS``), ``avc ecp-target`` at the far
#: end of a ``udp`` run, and the truth that ``avc analyze`` and the live view score a run against
#: (:meth:`avc_ros.config.Config.simulated_plant`); :mod:`avc_ros.core.scenario` builds them. The model itself
#: (m1 ... coulomb2) is the plant node's schema, shared with the other nodes through ``/**``.
SIMULATED_PLANT: dict[str, Param] = {
    "disturbance_amplitude": Param(2.0, "F0 of f = F0 sin(omega t + phase) (N), section 6", "nonnegative"),
    "disturbance_frequency": Param(12.0, "omega of the disturbance (rad/s), section 6", "nonnegative"),
    "disturbance_phase": Param(0.0, "phase of the disturbance at t = 0 (rad)"),
    **DISTURBANCE_PARAMS,  # a changing disturbance (step, chirp) and a second harmonic, issue 11
    "integration_substeps": Param(1, "RK4 steps per sample period", "positive", high=1000),
    "encoder_counts_per_meter": Param(0.0, "encoder resolution (counts/m); 0 = exact positions", "nonnegative"),
    "encoder_grid_offset": Param(
        0.0,
        "counts: where the encoder's count grid sits against the rest position (x reads round(x c + offset) / "
        "c); 0 = rest at the middle of a count; a real encoder reset at rest has an unknown one",
        "",
        low=-0.5,
        high=0.5,
    ),
    "position_noise_std": Param(0.0, "Gaussian position noise (m)", "nonnegative"),
    "velocity_from_positions": Param(False, "velocities differenced from measured positions, as on the ECP"),
    "velocity_filter_cutoff": Param(0.0, "low-pass corner on differenced velocity (Hz); 0 = none", "nonnegative"),
    "noise_seed": Param(0, "seed of the position noise", "nonnegative"),
}


@dataclass(frozen=True)
class VaryingDisturbance:
    """A phase-continuous time-varying harmonic disturbance f(t) = A(t) sin(theta(t)) + A2 sin(omega2 t + phase2), N.

    ``profile``:

    ``constant``
        A = ``amplitude``, theta = ``omega`` t + ``phase`` (the same numbers as :class:`HarmonicDisturbance`).
    ``step``
        Before ``change_time`` T as constant; from T on, amplitude ``amplitude_final`` and frequency
        ``omega_final``, theta(t) = omega T + phase + omega_final (t - T): the phase is continuous.
    ``chirp``
        For 0 <= t < T, omega(t) = omega + (omega_final - omega) t / T and A(t) = amplitude +
        (amplitude_final - amplitude) t / T (linear), theta = phase + integral of omega(t); after T constant at
        the final values, phase-continuous.

    ``second_amplitude`` (N), ``second_omega`` (rad/s), ``second_phase`` (rad) add a second, stationary
    harmonic: a disturbance outside the single-harmonic model of eq. (16).
    """

    amplitude: float = 2.0
    omega: float = 12.0
    phase: float = 0.0
    profile: str = "constant"
    change_time: float | None = None
    omega_final: float = 12.0
    amplitude_final: float = 2.0
    second_amplitude: float = 0.0
    second_omega: float = 0.0
    second_phase: float = 0.0

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"unknown disturbance profile {self.profile!r}; choose one of {', '.join(PROFILES)}")
        if self.profile != "constant" and not (self.change_time is not None and self.change_time > 0.0):
            raise ValueError(f"a {self.profile} disturbance needs change_time > 0 (s)")

    def _theta(self, t: float) -> tuple[float, float, float, float, float]:
        """(A, A', theta, theta', theta'') of the first harmonic at t."""
        a0, w0 = self.amplitude, self.omega
        if self.profile == "constant":
            return a0, 0.0, w0 * t + self.phase, w0, 0.0
        tc = self.change_time
        a1, w1 = self.amplitude_final, self.omega_final
        if self.profile == "step":
            if t < tc:
                return a0, 0.0, w0 * t + self.phase, w0, 0.0
            return a1, 0.0, w0 * tc + self.phase + w1 * (t - tc), w1, 0.0
        # chirp
        rate = (w1 - w0) / tc
        da = (a1 - a0) / tc
        if t < tc:
            return a0 + da * t, da, self.phase + w0 * t + 0.5 * rate * t * t, w0 + rate * t, rate
        return a1, 0.0, self.phase + w0 * tc + 0.5 * rate * tc * tc + w1 * (t - tc), w1, 0.0

    def force(self, t: float) -> float:
        a, _, th, _, _ = self._theta(t)
        f = a * math.sin(th)
        if self.second_amplitude != 0.0:
            f += self.second_amplitude * math.sin(self.second_omega * t + self.second_phase)
        return f

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """f, f', f'' at time t (exact; a step is differentiated on its current side)."""
        a, da, th, w, dw = self._theta(t)
        s, c = math.sin(th), math.cos(th)
        f = a * s
        df = da * s + a * w * c
        ddf = 2.0 * da * w * c + a * dw * c - a * w * w * s
        if self.second_amplitude != 0.0:
            a2, w2 = self.second_amplitude, self.second_omega
            s2, c2 = math.sin(w2 * t + self.second_phase), math.cos(w2 * t + self.second_phase)
            f += a2 * s2
            df += a2 * w2 * c2
            ddf -= a2 * w2 * w2 * s2
        return f, df, ddf

    def true_omega(self, t: float) -> float:
        """Instantaneous frequency theta'(t) (rad/s) of the first (main) harmonic."""
        return self._theta(t)[3]

    def true_amplitude(self, t: float) -> float:
        """Amplitude A(t) (N) of the first (main) harmonic."""
        return self._theta(t)[0]

    def phase_at(self, t: float) -> float:
        """theta(t) - theta'(t) t (rad): the phase at t = 0 of the harmonic that matches f near t."""
        _, _, th, w, _ = self._theta(t)
        return th - w * t


class TwoDofPlant:
    """The 2-DOF nonlinear plant of eqs. (8)-(9), stepped with the force held over each sample.

    State ``(x1, v1, x2, v2)`` = (z1, z2, z3, z4). The control force ``u`` acts on
    the absorber mass m2, the disturbance on the primary mass m1. :meth:`step`
    integrates one sample with classical RK4 (``substeps`` stages per sample);
    ``u`` is held constant over the sample (zero-order hold) while the
    disturbance ``disturbance.force(t)`` is evaluated at each stage time.
    """

    def __init__(self, params: TwoDofParameters, disturbance=None, state=(0.0, 0.0, 0.0, 0.0), t0=0.0, substeps=1):
        self.p = params
        self.disturbance = disturbance if disturbance is not None else HarmonicDisturbance(0.0, 0.0, 0.0)
        self.state = CartState(*(float(v) for v in state))
        self.t = float(t0)
        self.substeps = int(substeps)
        # compiled where numba is loaded already (the loop's other kernels: avc sim, the graph's sim driver), and
        # then now, not in the loop; interpreted elsewhere (avc analyze: numba's import would cost more than it saves)
        if compiled.loaded() and compiled.bind(__name__):
            _rk4_step(self._prm, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def p(self) -> TwoDofParameters:
        """The plant's parameters (eq. 8); may be replaced between steps (the sim driver's travel brake does)."""
        return self._p

    @p.setter
    def p(self, params: TwoDofParameters) -> None:
        self._p = params
        self._prm = _parameter_vector(params)

    def accelerations(self, x1: float, v1: float, x2: float, v2: float, u: float, f: float) -> tuple[float, float]:
        """x1'' and x2'' from eq. (8) for force u on m2 and disturbance f on m1, with the optional dampers and
        Coulomb friction (:func:`coulomb_force`)."""
        return _accelerations(self._prm, x1, v1, x2, v2, u, f)

    def step(self, u: float, h: float) -> CartState:
        """Advance by one sample period ``h`` (s) under the held force ``u`` (N)."""
        x1, v1, x2, v2 = self.state
        t = self.t
        n = self.substeps
        dt = h / n
        hd = 0.5 * dt
        force = self.disturbance.force
        prm = self._prm
        u = float(u)
        f_end = force(t)
        for i in range(n):
            ts = t + i * dt
            f0, fm, f_end = f_end, force(ts + hd), force(ts + dt)
            x1, v1, x2, v2 = _rk4_step(prm, x1, v1, x2, v2, u, dt, f0, fm, f_end)
        self.state = CartState(x1, v1, x2, v2)
        self.t = t + h
        return self.state


def _parameter_vector(p: TwoDofParameters):
    """(m1, m2, k1, k2, k1p, k2p, c1, c2, coulomb1, coulomb2) as the float64 array the kernels below take."""
    import numpy as np

    return np.array([p.m1, p.m2, p.k1, p.k2, p.k1p, p.k2p, p.c1, p.c2, p.coulomb1, p.coulomb2], dtype=np.float64)


@lazy_kernel
def _accelerations(p, x1, v1, x2, v2, u, f):
    """x1'' and x2'' of eq. (8), ``p`` from :func:`_parameter_vector`: the one place the plant's equations are written
    (:meth:`TwoDofPlant.accelerations`; the friction is :func:`coulomb_force`'s, written out for the compiler)."""
    r = x2 - x1
    coupling = p[3] * r + p[5] * r * r * r + p[7] * (v2 - v1)
    a1 = coupling - p[2] * x1 - p[4] * x1 * x1 * x1 - p[6] * v1 + f
    a2 = u - coupling
    if p[8] != 0.0:
        a1 -= p[8] * math.tanh(v1 / COULOMB_VELOCITY)
    if p[9] != 0.0:
        a2 -= p[9] * math.tanh(v2 / COULOMB_VELOCITY)
    return a1 / p[0], a2 / p[1]


@lazy_kernel
def _rk4_step(p, x1, v1, x2, v2, u, dt, f0, fm, f_end):
    """One classical RK4 step of ``dt`` s of eq. (8) under the held force u (N), with the disturbance f0, fm, f_end
    (N) at the step's start, middle and end; returns (x1, v1, x2, v2)."""
    hd = 0.5 * dt
    a1, b1 = _accelerations(p, x1, v1, x2, v2, u, f0)
    w1, w2 = v1 + hd * a1, v2 + hd * b1
    a2, b2 = _accelerations(p, x1 + hd * v1, w1, x2 + hd * v2, w2, u, fm)
    y1, y2 = v1 + hd * a2, v2 + hd * b2
    a3, b3 = _accelerations(p, x1 + hd * w1, y1, x2 + hd * w2, y2, u, fm)
    z1, z2 = v1 + dt * a3, v2 + dt * b3
    a4, b4 = _accelerations(p, x1 + dt * y1, z1, x2 + dt * y2, z2, u, f_end)
    x1 += dt / 6.0 * (v1 + 2.0 * w1 + 2.0 * y1 + z1)
    x2 += dt / 6.0 * (v2 + 2.0 * w2 + 2.0 * y2 + z2)
    v1 += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    v2 += dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return x1, v1, x2, v2


@dataclass(frozen=True)
class MassSpringDamperParameters:
    """The 1-DOF system of eq. (1); defaults are the ECP values of section 2.2."""

    m: float = 2.2685
    c: float = 4.1241
    k: float = 356.56


class MassSpringDamper:
    """m x'' + c x' + k x = u + f(t), eq. (1), RK4 with the force held over each sample."""

    def __init__(self, params: MassSpringDamperParameters, disturbance=None, state=(0.0, 0.0), t0=0.0):
        self.p = params
        self.disturbance = disturbance if disturbance is not None else HarmonicDisturbance(0.0, 0.0, 0.0)
        self.state = tuple(float(v) for v in state)
        self.t = float(t0)

    def step(self, u: float, h: float) -> tuple[float, float]:
        p = self.p
        x, v = self.state
        t = self.t
        f = self.disturbance.force

        def acc(ts, xs, vs):
            return (u + f(ts) - p.c * vs - p.k * xs) / p.m

        hd = 0.5 * h
        a1 = acc(t, x, v)
        a2 = acc(t + hd, x + hd * v, v + hd * a1)
        a3 = acc(t + hd, x + hd * (v + hd * a1), v + hd * a2)
        a4 = acc(t + h, x + h * (v + hd * a2), v + h * a3)
        x += h / 6.0 * (v + 2.0 * (v + hd * a1) + 2.0 * (v + hd * a2) + (v + h * a3))
        v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self.state = (x, v)
        self.t = t + h
        return self.state
