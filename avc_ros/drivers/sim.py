"""``sim``: the simulated ECP rectilinear plant as a driver (the core model, sensor and disturbance)."""

from __future__ import annotations

from ..core import scenario
from .base import Driver, Sample


class SimDriver(Driver):
    """Sample-synchronous simulated plant.

    ``read()`` returns the measurement at the current sample time, once;
    ``write(u)`` holds the force u (N) over one sample period and advances to
    the next sample, exactly as :func:`avc_ros.core.simulation.simulate_closed_loop`.
    Inactive (actuator off), each further ``read()`` lets one period pass at zero force.
    """

    name = "sim"
    synchronous = True

    def on_configure(self, params: dict) -> None:
        self.h = self.sample_period = params["sample_period"]
        self.plant = scenario.build_plant(params)
        self.sensor = scenario.build_sensor(params)
        self.disturbance = self.plant.disturbance
        self.k = 0
        self.t0 = self.plant.t
        self.applied = 0.0
        self.unread = True

    @property
    def t(self) -> float:
        """Current sample time (s): t0 + k h, computed as the offline loop does."""
        return self.t0 + self.k * self.h

    def on_read(self, timeout: float) -> Sample | None:
        if not self.unread and self.state == "inactive":
            self.on_write(0.0)  # time passes with the actuator off
        if not self.unread:
            return None
        self.unread = False
        return Sample(self.t, self.sensor.measure(*self.plant.state), self.applied)

    def true_disturbance(self) -> float:
        """f(t) at the current sample (N); only a simulation knows it."""
        return self.disturbance.force(self.t)

    def on_write(self, force: float) -> None:
        """Apply u (N) zero-order-hold over [t, t + h] and advance one sample."""
        self.plant.step(force, self.h)
        self.applied = force
        self.k += 1
        self.unread = True

    def on_deactivate(self) -> None:
        self.applied = 0.0
