"""Plant models of the chapter, integrated with a zero-order hold on the control force.

All quantities are SI: positions in m, velocities in m/s, forces in N, masses
in kg, linear stiffness in N/m, cubic stiffness in N/m^3, damping in N s/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .state import CartState


@dataclass(frozen=True)
class TwoDofParameters:
    """Primary mass plus active absorber, eq. (8); defaults are Table 1.

    ``c1`` damps the primary mass against ground and ``c2`` the relative motion
    of the absorber. The chapter designs with c1 ~ 0 and c2 = 0 (the defaults);
    a simulated plant may add them to test robustness.
    """

    m1: float = 10.0
    m2: float = 2.0
    k1: float = 1000.0
    k2: float = 200.0
    k1p: float = 100.0
    k2p: float = 50.0
    c1: float = 0.0
    c2: float = 0.0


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

    def accelerations(self, x1: float, v1: float, x2: float, v2: float, u: float, f: float) -> tuple[float, float]:
        """x1'' and x2'' from eq. (8) for force u on m2 and disturbance f on m1, with the optional dampers."""
        p = self.p
        r = x2 - x1
        coupling = p.k2 * r + p.k2p * r * r * r + p.c2 * (v2 - v1)
        return (coupling - p.k1 * x1 - p.k1p * x1 * x1 * x1 - p.c1 * v1 + f) / p.m1, (u - coupling) / p.m2

    def step(self, u: float, h: float) -> CartState:
        """Advance by one sample period ``h`` (s) under the held force ``u`` (N)."""
        x1, v1, x2, v2 = self.state
        t = self.t
        n = self.substeps
        dt = h / n
        hd = 0.5 * dt
        acc = self.accelerations
        force = self.disturbance.force
        f_end = force(t)
        for i in range(n):
            ts = t + i * dt
            f0, fm, f_end = f_end, force(ts + hd), force(ts + dt)
            a1, b1 = acc(x1, v1, x2, v2, u, f0)
            w1, w2 = v1 + hd * a1, v2 + hd * b1
            a2, b2 = acc(x1 + hd * v1, w1, x2 + hd * v2, w2, u, fm)
            y1, y2 = v1 + hd * a2, v2 + hd * b2
            a3, b3 = acc(x1 + hd * w1, y1, x2 + hd * w2, y2, u, fm)
            z1, z2 = v1 + dt * a3, v2 + dt * b3
            a4, b4 = acc(x1 + dt * y1, z1, x2 + dt * y2, z2, u, f_end)
            x1 += dt / 6.0 * (v1 + 2.0 * w1 + 2.0 * y1 + z1)
            x2 += dt / 6.0 * (v2 + 2.0 * w2 + 2.0 * y2 + z2)
            v1 += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            v2 += dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.state = CartState(x1, v1, x2, v2)
        self.t = t + h
        return self.state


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
