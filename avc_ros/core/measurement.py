"""What the controller and identifier see of the plant: encoder positions and velocities.

The ECP rectilinear plant measures cart positions with incremental encoders
(about 226,600 counts per metre) and nothing else; its velocities come from
differencing positions. The simulator can also hand out the exact velocities.
"""

from __future__ import annotations

import math
import random

from .state import CartState


class Sensor:
    """Measurement model for the two cart positions (m) and velocities (m/s).

    Parameters
    ----------
    sample_period:
        Sample period h in s.
    counts_per_meter:
        Encoder resolution; positions are rounded to whole counts. 0 = exact positions.
    grid_offset:
        Where the count grid sits against the rest position, in counts (-0.5..0.5): a position x reads
        round(x c + grid_offset) / c. 0 puts the rest position at the middle of a count; an encoder reset
        with the cart at rest reads 0 there for any offset, so the offset of a real one is unknown and
        uniform over the count. A moving cart's reading is then grid_offset / c too high on average: a
        constant sensor offset of up to half a count.
    noise_std:
        Standard deviation (m) of Gaussian noise added to each position before quantization.
    velocity_from_positions:
        If true, velocities are the backward difference of consecutive measured
        positions, optionally low-pass filtered; otherwise the true velocities
        are passed through (plus nothing).
    velocity_filter_cutoff:
        Corner frequency (Hz) of a first-order low-pass on the differenced
        velocity; 0 = plain differencing.
    seed:
        Seed of the noise generator, so that runs are reproducible.
    """

    def __init__(
        self,
        sample_period: float,
        counts_per_meter: float = 0.0,
        noise_std: float = 0.0,
        grid_offset: float = 0.0,
        velocity_from_positions: bool = False,
        velocity_filter_cutoff: float = 0.0,
        seed: int = 0,
    ):
        self.h = float(sample_period)
        self.counts_per_meter = float(counts_per_meter)
        if not -0.5 <= grid_offset <= 0.5:
            raise ValueError(f"grid_offset = {grid_offset!r}: counts, within -0.5..0.5")
        self.grid_offset = float(grid_offset)
        self.noise_std = float(noise_std)
        self.velocity_from_positions = bool(velocity_from_positions)
        self.alpha = (
            1.0 - math.exp(-2.0 * math.pi * velocity_filter_cutoff * self.h) if velocity_filter_cutoff > 0 else 1.0
        )
        self._rng = random.Random(seed)
        self._prev = None
        self._vel = (0.0, 0.0)

    def position(self, x: float) -> float:
        """One measured position: noise, then encoder quantization."""
        if self.noise_std > 0.0:
            x += self._rng.gauss(0.0, self.noise_std)
        if self.counts_per_meter > 0.0:
            x = round(x * self.counts_per_meter + self.grid_offset) / self.counts_per_meter
        return x

    def measure(self, x1: float, v1: float, x2: float, v2: float) -> CartState:
        """The measured state for the true state (x1, v1, x2, v2) at this sample."""
        m1 = self.position(x1)
        m2 = self.position(x2)
        if not self.velocity_from_positions:
            return CartState(m1, v1, m2, v2)
        if self._prev is None:
            d1 = d2 = 0.0
        else:
            d1 = (m1 - self._prev[0]) / self.h
            d2 = (m2 - self._prev[1]) / self.h
        self._prev = (m1, m2)
        a = self.alpha
        f1 = self._vel[0] + a * (d1 - self._vel[0])
        f2 = self._vel[1] + a * (d2 - self._vel[1])
        self._vel = (f1, f2)
        return CartState(m1, f1, m2, f2)
