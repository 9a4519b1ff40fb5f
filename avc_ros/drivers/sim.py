"""The simulated ECP rectilinear plant as a driver: the core model, sensor and disturbance of one configuration."""

from __future__ import annotations

from ..core import scenario


class SimDriver:
    """Sample-synchronous simulated plant.

    ``read()`` returns the measurement at the current sample time;
    ``write(u)`` holds the force u (N) over one sample period and advances to
    the next sample, exactly as :func:`avc_ros.core.simulation.simulate_closed_loop`.
    """

    name = "sim"

    def __init__(self, plant_params: dict):
        self.h = plant_params["sample_period"]
        self.plant = scenario.build_plant(plant_params)
        self.sensor = scenario.build_sensor(plant_params)
        self.disturbance = self.plant.disturbance
        self.k = 0
        self.t0 = self.plant.t

    @property
    def t(self) -> float:
        """Current sample time (s): t0 + k h, computed as the offline loop does."""
        return self.t0 + self.k * self.h

    def read(self) -> tuple[float, float, float, float, float]:
        """(t, x1, v1, x2, v2) measured at the current sample (s, m, m/s)."""
        return (self.t, *self.sensor.measure(*self.plant.state))

    def true_disturbance(self) -> float:
        """f(t) at the current sample (N); only a simulation knows it."""
        return self.disturbance.force(self.t)

    def true_position(self) -> float:
        return self.plant.state[0]

    def write(self, u: float) -> None:
        """Apply u (N) zero-order-hold over [t, t + h] and advance one sample."""
        self.plant.step(u, self.h)
        self.k += 1
