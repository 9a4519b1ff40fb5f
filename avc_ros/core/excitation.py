"""The excitation of ``avc identify-plant``: a multisine force on the absorber cart, its amplitude governed by the
travel it produces.

u(t) = g(t) s(t), with s a unit multisine (:func:`multisine`): equal-amplitude lines on the grid
k 2 pi / period in [band_low, band_high] (rad/s), Schroeder phases (a low crest factor), scaled to peak 1 over
the period. The plant is unknown when the excitation starts, so the gain g (N) is set from the travel the
excitation produces (a gain schedule on the measured positions, no model):

- g starts at ``start_force`` (N) and is revised every ``block`` s: multiplied by
  target / peak, within [1/2, 3/2], where peak is the largest of |x1| / x1_max and |x2| / x2_max over the block
  just ended (target 0.7): the carts settle at about 70 % of the travel the user allows (``x1_max``, ``x2_max``,
  m), which is where the cubic springs k1p, k2p show;
- at any sample where |x1| > 0.85 x1_max or |x2| > 0.85 x2_max, g is halved at once (at most once per 50 ms);
- g never exceeds ``max_force`` (N, within the force limit) and the force changes by at most
  g * max |s'| per second (well within the slew limit for band_high <= 60 rad/s).

The safety layer's force, slew and travel limits stay in force behind this law (the plant's host loop applies
them to every driver); a travel fault there ends the run as any other.
"""

from __future__ import annotations

import math

import numpy as np

from .control import ControlLaw
from .params import Param
from .state import CartState

PARAMS: dict[str, Param] = {
    "excitation_x1_max": Param(
        0.03, "m, |x1| the identification excitation may reach (keep it inside plant_node.x1_limit)", "positive"
    ),
    "excitation_x2_max": Param(
        0.06, "m, |x2| the identification excitation may reach (keep it inside plant_node.x2_limit)", "positive"
    ),
    "excitation_max_force": Param(0.0, "N, largest excitation amplitude; 0 = 0.9 force_limit", "nonnegative"),
    "excitation_start_force": Param(2.0, "N, the excitation's amplitude in its first block", "positive"),
    "excitation_band_low": Param(1.0, "rad/s, lowest line of the multisine", "positive"),
    "excitation_band_high": Param(40.0, "rad/s, highest line of the multisine", "positive"),
    "excitation_period": Param(10.0, "s, period of the multisine (its line spacing is 2 pi / period)", "positive"),
    "excitation_block": Param(1.0, "s, how often the amplitude is revised from the travel reached", "positive"),
}

_TARGET = 0.7  # fraction of x_max the governor aims at
_GUARD = 0.85  # fraction of x_max at which the gain is halved at once
_GUARD_HOLD = 0.05  # s between two halvings


def multisine(period: float, band_low: float, band_high: float):
    """(omegas rad/s, phases rad, scale): s(t) = scale * sum_k cos(omega_k t + phase_k) has peak 1 over a period.

    Schroeder phases phase_k = -pi k (k - 1) / n give a crest factor near sqrt(2) for n equal lines."""
    dw = 2.0 * math.pi / period
    k = np.arange(max(1, math.ceil(band_low / dw)), math.floor(band_high / dw) + 1)
    if len(k) == 0:
        raise ValueError(f"no multisine line between {band_low} and {band_high} rad/s with period {period} s")
    omegas = k * dw
    n = len(k)
    phases = -math.pi * np.arange(n) * (np.arange(n) - 1) / n
    t = np.linspace(0.0, period, 20001)
    peak = float(np.max(np.abs(np.cos(np.outer(t, omegas) + phases).sum(axis=1))))
    return omegas, phases, 1.0 / peak


class Excitation(ControlLaw):
    """The identification excitation as a control law (see the module docstring); ``section`` holds
    :data:`PARAMS` and ``force_limit``."""

    def __init__(self, section: dict, sample_period: float):
        self.h = float(sample_period)
        self.force_limit = float(section["force_limit"])
        limit = section["excitation_max_force"] or 0.9 * self.force_limit
        self.max_force = min(float(limit), self.force_limit)
        self.x_max = (float(section["excitation_x1_max"]), float(section["excitation_x2_max"]))
        self.start_force = min(float(section["excitation_start_force"]), self.max_force)
        self.block = float(section["excitation_block"])
        self.omegas, self.phases, self.scale = multisine(
            section["excitation_period"], section["excitation_band_low"], section["excitation_band_high"]
        )
        self.reset()

    def reset(self) -> None:
        self.gain = self.start_force
        self.block_start = None
        self.peak = 0.0
        self.last_guard = -math.inf
        self.gains: list[tuple[float, float]] = []  # (t s, gain N) at each revision, for the record

    def signal(self, t: float) -> float:
        """s(t), the unit multisine (peak 1)."""
        return self.scale * float(np.cos(self.omegas * t + self.phases).sum())

    def force(self, t: float, state: CartState, reference, status, applied: float) -> float:
        if self.block_start is None:
            self.block_start = t
            self.gains.append((t, self.gain))
        rel = max(abs(state.x1) / self.x_max[0], abs(state.x2) / self.x_max[1])
        if not math.isfinite(rel):
            return 0.0
        self.peak = max(self.peak, rel)
        if rel > _GUARD and t - self.last_guard >= _GUARD_HOLD:
            self.gain *= 0.5
            self.last_guard = t
            self.gains.append((t, self.gain))
        if t - self.block_start >= self.block - 0.5 * self.h:
            factor = _TARGET / self.peak if self.peak > 0 else 1.5
            self.gain = min(self.max_force, self.gain * min(1.5, max(0.5, factor)))
            self.block_start, self.peak = t, 0.0
            self.gains.append((t, self.gain))
        u = self.gain * self.signal(t)
        self.saturated = abs(u) > self.force_limit
        return max(-self.force_limit, min(self.force_limit, u))
