"""Differential-flatness tracking controller, eqs. (10)-(13), with certainty equivalence, eq. (23).

The flat output is L = z1 = x1. With the whole state measured, L, L', L'' and
L''' are explicit functions of (z1..z4) and of the disturbance f, f' (L'' from
the second state equation of (9), L''' its time derivative), and L'''' is
affine in u with the never-vanishing coefficient (k2 + 3 k2p (z3 - z1)^2)/(m1 m2).
Imposing L'''' = v with the outer loop of eq. (12) gives the tracking-error
dynamics of eq. (13).

Two equivalent forms are implemented:

``state`` (default)
    u solved directly from L'''' = v in state coordinates.
``flat``
    The chapter's route: z3 from eq. (10) as a function of (L, L'', f), its
    second derivative through the chain rule, and u = m2 z3'' + k2 (z3 - L) +
    k2p (z3 - L)^3, eq. (11)/(23). The two agree to rounding.
"""

from __future__ import annotations

import math

from .plant import TwoDofParameters, spring_force_phi, spring_force_phi_rate

FORMS = ("state", "flat")


def beta_coefficients(zeta: float, omega_n: float) -> tuple[float, float, float, float]:
    """(beta0, beta1, beta2, beta3) of (s^2 + 2 zeta wn s + wn^2)^2 = s^4 + b3 s^3 + b2 s^2 + b1 s + b0 (section 6)."""
    return (
        omega_n**4,
        4.0 * zeta * omega_n**3,
        2.0 * omega_n**2 + 4.0 * zeta**2 * omega_n**2,
        4.0 * zeta * omega_n,
    )


def absorber_deflection_eq10(p: TwoDofParameters, d: float) -> float:
    """z3 - L from eq. (10): the real root r of k2p r^3 + k2 r = d.

    The chapter's closed form (Cardano), with d = m1 L'' + k1 L + k1p L^3 - f.
    The root is odd in d; evaluating the formula at |d| and restoring the sign
    avoids the cancellation of 108 d + 12 sqrt(...) for large negative d.
    """
    k2, k2p = p.k2, p.k2p
    ad = abs(d)
    a = k2p * k2p * (108.0 * ad + 12.0 * math.sqrt(3.0 * (4.0 * k2**3 + 27.0 * k2p * ad * ad) / k2p))
    a13 = a ** (1.0 / 3.0)
    r = a13 / (6.0 * k2p) - 2.0 * k2 / a13
    return math.copysign(r, d)


class FlatnessController:
    """Certainty-equivalence flatness controller of eq. (23).

    Parameters
    ----------
    params:
        Model used by the controller (Table 1; c1 = c2 = 0 in the design).
    zeta, omega_n:
        Closed-loop tracking-error polynomial (s^2 + 2 zeta wn s + wn^2)^2.
    force_limit:
        |u| is clipped to this value (N); ``math.inf`` disables clipping.
    form:
        ``"state"`` or ``"flat"`` (see the module docstring).
    """

    def __init__(
        self,
        params: TwoDofParameters,
        zeta: float = 0.7071,
        omega_n: float = 10.0,
        force_limit: float = 50.0,
        form: str = "state",
    ):
        if form not in FORMS:
            raise ValueError(f"unknown controller form {form!r}; choose one of {', '.join(FORMS)}")
        self.p = params
        self.beta = beta_coefficients(zeta, omega_n)
        self.force_limit = float(force_limit)
        self.form = form
        self.saturated = False
        self.unclipped = 0.0

    def set_poles(self, zeta: float, omega_n: float) -> None:
        """New tracking-error poles (s^2 + 2 zeta wn s + wn^2)^2 (wn in rad/s), from the next force on."""
        self.beta = beta_coefficients(zeta, omega_n)

    def outer_loop(self, lder, ref) -> float:
        """v of eq. (12): ``lder`` = (L, L', L'', L''') measured, ``ref`` = L* and its 4 derivatives."""
        b0, b1, b2, b3 = self.beta
        return (
            ref[4]
            - b3 * (lder[3] - ref[3])
            - b2 * (lder[2] - ref[2])
            - b1 * (lder[1] - ref[1])
            - b0 * (lder[0] - ref[0])
        )

    def flat_output_derivatives(self, x1, v1, x2, v2, f, df) -> tuple[float, float, float, float]:
        """(L, L', L'', L''') from the state and the disturbance (eq. 9 and its derivative)."""
        p = self.p
        l2 = (f - spring_force_phi(p, x1, x2)) / p.m1
        l3 = (df - spring_force_phi_rate(p, x1, x2, v1, v2)) / p.m1
        return x1, v1, l2, l3

    def force(self, x1, v1, x2, v2, ref, f=0.0, df=0.0, ddf=0.0) -> float:
        """Control force u (N) on the absorber for the measured state and reference ``ref``.

        ``f, df, ddf`` are the (estimated) disturbance and its first two derivatives.
        """
        lder = self.flat_output_derivatives(x1, v1, x2, v2, f, df)
        v = self.outer_loop(lder, ref)
        if self.form == "state":
            u = self._force_state(x1, v1, x2, v2, lder[2], v, ddf)
        else:
            u = self._force_flat(lder, v, f, df, ddf)
        self.unclipped = u
        lim = self.force_limit
        self.saturated = abs(u) > lim
        if u > lim:
            return lim
        if u < -lim:
            return -lim
        return u

    def _force_state(self, x1, v1, x2, v2, l2, v, ddf) -> float:
        p = self.p
        r = x2 - x1
        rd = v2 - v1
        kr = p.k2 + 3.0 * p.k2p * r * r
        # phi'' = k1 L'' + 3 k1p (2 x1 v1^2 + x1^2 L'') - 6 k2p r rd^2 - kr (x2'' - L''), and m1 L'''' = f'' - phi''
        known = p.k1 * l2 + 3.0 * p.k1p * (2.0 * x1 * v1 * v1 + x1 * x1 * l2) - 6.0 * p.k2p * r * rd * rd
        x2dd = l2 + (known - ddf + p.m1 * v) / kr
        return p.m2 * x2dd + p.k2 * r + p.k2p * r * r * r

    def _force_flat(self, lder, v, f, df, ddf) -> float:
        p = self.p
        l0, l1, l2, l3 = lder
        d = p.m1 * l2 + p.k1 * l0 + p.k1p * l0**3 - f
        d1 = p.m1 * l3 + p.k1 * l1 + 3.0 * p.k1p * l0 * l0 * l1 - df
        d2 = p.m1 * v + p.k1 * l2 + 3.0 * p.k1p * (2.0 * l0 * l1 * l1 + l0 * l0 * l2) - ddf
        r = absorber_deflection_eq10(p, d)
        dr = 1.0 / (p.k2 + 3.0 * p.k2p * r * r)  # dr/dd
        ddr = -6.0 * p.k2p * r * dr**3  # d^2 r / dd^2
        z3dd = l2 + ddr * d1 * d1 + dr * d2
        return p.m2 * z3dd + p.k2 * r + p.k2p * r**3
