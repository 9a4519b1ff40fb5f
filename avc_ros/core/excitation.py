"""The excitation of ``avc identify-plant``: a multisine force on the absorber cart, its amplitude governed by the
travel it produces.

u(t) = g(t) s(t), with s a unit multisine (:func:`multisine`): equal-amplitude lines on the grid
k 2 pi / period in [band_low, band_high] (rad/s), Schroeder phases (a low crest factor), scaled to peak 1 over
the period. The plant is unknown when the excitation starts, so the gain g (N) is set from the travel the
excitation produces (a gain schedule on the measured positions, no model):

- g starts at ``start_force`` (N) and is revised every ``block`` s: multiplied by
  target / peak, within [1/2, 3/2], where peak is the largest of |x1| / x1_max and |x2| / x2_max over the block
  just ended (target 0.7 of the travel the user allows, ``x1_max``, ``x2_max``, m, where the cubic springs k1p,
  k2p show); the response to a new gain shows only after the plant's transient, so the peaks overshoot: up to
  1.3 x_max measured (``avc identify-plant`` requires x_max <= 0.7 of the travel limits);
- at any sample where |x1| > 0.85 x1_max or |x2| > 0.85 x2_max, g is halved at once (at most once per 50 ms,
  never below start_force / 4);
- the absorber is braked throughout: u = g s(t) - ``brake`` v2 (N s/m; v2 the position change over 20 samples /
  20 h), so that a lightly damped resonance does not ring at the travel after the gain is lowered (without it, on a
  plant with c2 = 0.05 N s/m, x2 rang at 40 mm for the whole run and the gain fell to nothing). The brake is part
  of the applied force the identification uses, not of the plant: it does not bias c2;
- after the first period the lines are re-weighted by the travel of x1 each produced per travel of x2
  (:meth:`Excitation._reweight`), so that x1 too reaches its travel on a plant whose absorber moves much more
  than its primary (without it, x1 stayed at 10 mm on such plants, too little for k1p);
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
    "excitation_brake": Param(
        10.0, "N s/m, damping the excitation adds on the absorber cart (a recorded force); 0 = none", "nonnegative"
    ),
}

_TARGET = 0.7  # fraction of x_max the governor aims at
_GUARD = 0.85  # fraction of x_max at which the gain is halved at once
_GUARD_HOLD = 0.05  # s between two halvings
_BRAKE_SPAN = 20  # samples over which the brake's velocity is differenced (less of the sensor's noise fed back)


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
    return omegas, phases, 1.0 / peak_of(omegas, phases, np.ones(n), period)


def peak_of(omegas, phases, amplitudes, period: float, points: int = 4001) -> float:
    """The largest |sum_k a_k cos(omega_k t + phase_k)| over one period (on ``points`` times)."""
    t = np.linspace(0.0, period, points)
    return float(np.max(np.abs(np.cos(np.outer(t, omegas) + phases) @ amplitudes)))


class Excitation(ControlLaw):
    """The identification excitation as a control law (see the module docstring); ``section`` holds
    :data:`PARAMS` and ``force_limit``."""

    name = "excitation"
    PARAMS = PARAMS

    @classmethod
    def from_params(cls, params: dict, context) -> Excitation:
        return cls({**params, "force_limit": context.force_limit}, context.sample_period)

    def __init__(self, section: dict, sample_period: float):
        self.h = float(sample_period)
        self.force_limit = float(section["force_limit"])
        limit = section["excitation_max_force"] or 0.9 * self.force_limit
        self.max_force = min(float(limit), self.force_limit)
        self.x_max = (float(section["excitation_x1_max"]), float(section["excitation_x2_max"]))
        self.start_force = min(float(section["excitation_start_force"]), self.max_force)
        self.block = float(section["excitation_block"])
        self.brake = float(section["excitation_brake"])
        self.period = float(section["excitation_period"])
        self.omegas, self.phases, self.scale = multisine(
            self.period, section["excitation_band_low"], section["excitation_band_high"]
        )
        self.reset()

    def reset(self) -> None:
        self.gain = self.start_force
        self.block_start = None
        self.start = None
        self.peak = 0.0
        self.last_guard = -math.inf
        self.gains: list[tuple[float, float]] = []  # (t s, gain N) at each revision, for the record
        self.amplitudes = np.ones(len(self.omegas))
        self.scale_now = self.scale
        self.spectra = np.zeros((2, len(self.omegas)), dtype=complex)  # sum of x e^{-i omega t}, first period
        self.weighted = False
        self.x2_past: list[float] = []  # the last _BRAKE_SPAN + 1 measured x2 (m), for the brake's velocity

    def signal(self, t: float) -> float:
        """s(t), the unit multisine (peak 1)."""
        return self.scale_now * float(np.cos(self.omegas * t + self.phases) @ self.amplitudes)

    def _reweight(self) -> None:
        """After the first period: each line's amplitude in proportion to the 4th power of the travel of x1 it
        produced per travel of x2 (both relative to what they may use), floor 0.01. A plant whose absorber moves
        much more than its primary (k1 / k2 large) then reaches the primary's travel, where k1p shows, near the
        primary's clamped frequency sqrt((k1 + k2) / m1), where the absorber stays nearly still (measured on 12
        development plants: x1 23-39 mm, k1p within 1.9 %, where the plain multisine left two at 10 mm and k1p
        58 % and 86 % off)."""
        s1, s2 = np.abs(self.spectra) / np.array(self.x_max)[:, None]
        ratio = s1 / np.maximum(s2, 1e-12 * max(float(s2.max()), 1e-300))
        if not np.all(np.isfinite(ratio)) or ratio.max() <= 0:
            return
        self.amplitudes = np.clip((ratio / ratio.max()) ** 4, 0.01, 1.0)
        self.scale_now = 1.0 / peak_of(self.omegas, self.phases, self.amplitudes, self.period)
        self.gain *= 0.5  # the response to the new signal is not known yet: the governor takes it up again
        self.weighted = True

    def force(self, t: float, state: CartState, reference, status, applied: float) -> float:
        if self.block_start is None:
            self.block_start = self.start = t
            self.gains.append((t, self.gain))
        if not self.weighted:
            if t - self.start < self.period - 0.5 * self.h:
                if math.isfinite(state.x1) and math.isfinite(state.x2):
                    # Hann-windowed: the first period is not periodic (the start-up transient), and the leakage of
                    # a resonant line would otherwise swamp its neighbours
                    rot = np.exp(-1j * self.omegas * t) * math.sin(math.pi * (t - self.start) / self.period) ** 2
                    self.spectra[0] += state.x1 * rot
                    self.spectra[1] += state.x2 * rot
            else:
                self._reweight()
        rel = max(abs(state.x1) / self.x_max[0], abs(state.x2) / self.x_max[1])
        if not math.isfinite(rel):
            return 0.0
        self.peak = max(self.peak, rel)
        self.x2_past = (self.x2_past + [state.x2])[-(_BRAKE_SPAN + 1) :]
        if rel > _GUARD and t - self.last_guard >= _GUARD_HOLD:
            self.gain = max(0.5 * self.gain, 0.25 * self.start_force)
            self.last_guard = t
            self.gains.append((t, self.gain))
        if t - self.block_start >= self.block - 0.5 * self.h:
            factor = _TARGET / self.peak if self.peak > 0 else 1.5
            self.gain = min(self.max_force, self.gain * min(1.5, max(0.5, factor)))
            self.block_start, self.peak = t, 0.0
            self.gains.append((t, self.gain))
        u = self.gain * self.signal(t)
        if len(self.x2_past) == _BRAKE_SPAN + 1:
            u -= self.brake * (self.x2_past[-1] - self.x2_past[0]) / (_BRAKE_SPAN * self.h)
        self.saturated = abs(u) > self.force_limit
        return max(-self.force_limit, min(self.force_limit, u))
