"""The planned flat-output trajectory L*(t) of eq. (24)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Coefficients r1..r6 of the Bezier polynomial of eq. (24).
BEZIER_R = (252.0, 1050.0, 1800.0, 1575.0, 700.0, 126.0)


def bezier_psi_coefficients() -> np.ndarray:
    """Ascending coefficients of psi(tau) = tau^5 (r1 - r2 tau + r3 tau^2 - r4 tau^3 + r5 tau^4 - r6 tau^5).

    The signs alternate (the chapter's extraction lost them); psi(0) = 0,
    psi(1) = 1 and derivatives 1..4 vanish at both ends.
    """
    c = np.zeros(11)
    for i, r in enumerate(BEZIER_R):
        c[5 + i] = (-1) ** i * r
    return c


@dataclass(frozen=True)
class BezierTrajectory:
    """L*(t): 0 before ``t_start``, psi((t - T1)/(T2 - T1)) * ``final_position`` between, then constant.

    Defaults are section 6: L-bar = 0.01 m, T1 = 5 s, T2 = 10 s.
    """

    final_position: float = 0.01
    t_start: float = 5.0
    t_end: float = 10.0

    def __post_init__(self):
        if not self.t_end > self.t_start:
            raise ValueError(f"trajectory end time {self.t_end} must be after its start time {self.t_start}")
        c = bezier_psi_coefficients()
        polys = []
        scale = 1.0 / (self.t_end - self.t_start)
        for order in range(5):
            # d^order/dt^order L*: coefficients in tau, highest power first for Horner
            polys.append(tuple(float(v) for v in (c * self.final_position * scale**order)[::-1]))
            c = np.polynomial.polynomial.polyder(c)
            c = np.concatenate((c, np.zeros(11 - len(c))))
        object.__setattr__(self, "_polys", tuple(polys))

    def positions(self, t) -> np.ndarray:
        """L*(t) at many times (an array) in one vectorized pass: the floats of ``evaluate(t)[0]`` each (the
        same operations in the same order)."""
        t = np.asarray(t, dtype=float)
        tau = (t - self.t_start) / (self.t_end - self.t_start)
        acc = np.zeros(t.shape)
        for c in self._polys[0]:
            acc = acc * tau + c
        return np.where(t <= self.t_start, 0.0, np.where(t >= self.t_end, self.final_position, acc))

    def evaluate(self, t: float) -> tuple[float, float, float, float, float]:
        """(L*, L*', L*'', L*''', L*'''') at time t (m, m/s, ..., m/s^4)."""
        if t <= self.t_start:
            return 0.0, 0.0, 0.0, 0.0, 0.0
        if t >= self.t_end:
            return self.final_position, 0.0, 0.0, 0.0, 0.0
        tau = (t - self.t_start) / (self.t_end - self.t_start)
        out = []
        for poly in self._polys:
            acc = 0.0
            for c in poly:
                acc = acc * tau + c
            out.append(acc)
        return tuple(out)
