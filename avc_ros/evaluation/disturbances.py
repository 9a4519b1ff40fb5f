"""Disturbances with a changing frequency, local to the peer comparison (issue 16).

Both are phase-continuous: f = F0 sin(theta(t)), theta' = omega(t).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FrequencyStep:
    """omega = omega_before until t_step, omega_after from then on (rad/s, s); F0 in N."""

    amplitude: float = 2.0
    omega_before: float = 12.0
    omega_after: float = 15.0
    t_step: float = 2.0

    def omega(self, t: float) -> float:
        return self.omega_before if t < self.t_step else self.omega_after

    def _theta(self, t: float) -> float:
        if t < self.t_step:
            return self.omega_before * t
        return self.omega_before * self.t_step + self.omega_after * (t - self.t_step)

    def force(self, t: float) -> float:
        return self.amplitude * math.sin(self._theta(t))

    def derivatives(self, t: float) -> tuple[float, float, float]:
        w, th = self.omega(t), self._theta(t)
        a = self.amplitude
        return a * math.sin(th), a * w * math.cos(th), -a * w * w * math.sin(th)


@dataclass(frozen=True)
class LinearChirp:
    """omega(t) = omega_start + (omega_end - omega_start) t / duration, then held (rad/s, s); F0 in N."""

    amplitude: float = 2.0
    omega_start: float = 10.0
    omega_end: float = 14.0
    duration: float = 5.0

    @property
    def rate(self) -> float:
        return (self.omega_end - self.omega_start) / self.duration

    def omega(self, t: float) -> float:
        return self.omega_start + self.rate * min(t, self.duration)

    def _theta(self, t: float) -> float:
        tc = min(t, self.duration)
        th = self.omega_start * tc + 0.5 * self.rate * tc * tc
        return th + self.omega_end * (t - tc)

    def force(self, t: float) -> float:
        return self.amplitude * math.sin(self._theta(t))

    def derivatives(self, t: float) -> tuple[float, float, float]:
        th, w = self._theta(t), self.omega(t)
        dw = self.rate if t < self.duration else 0.0
        a = self.amplitude
        s, c = math.sin(th), math.cos(th)
        return a * s, a * w * c, a * (dw * c - w * w * s)
