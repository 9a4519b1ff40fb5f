"""``sim``: the simulated ECP rectilinear plant as a driver (the core model, sensor and disturbance)."""

from __future__ import annotations

import dataclasses

from ..core import compiled, scenario
from ..core.params import Param
from ..core.plant import SIMULATED_PLANT, TwoDofPlant
from ..core.state import CartState
from .base import Driver, Sample


class SimDriver(Driver):
    """Sample-synchronous simulated plant.

    ``read()`` returns the measurement at the current sample time, once;
    ``write(u)`` holds the force u (N) over one sample period and advances to
    the next sample, exactly as :func:`avc_ros.core.simulation.simulate_closed_loop`.
    Inactive (actuator off), each further ``read()`` lets one period pass at zero force.

    ``read_inactive()`` (the plant node's low-rate state while not actuating) holds
    the plant: it returns the measurement at the current sample time, which the
    next loop ``read()`` then delivers unchanged (the sensor measures each sample
    once), and time does not pass. The simulation's time is the run's sample
    clock: it advances with the loop only (lockstep, or the realtime ticks, whose
    base continues the sample count after a deactivation). A simulation that
    evolved while inactive would start or resume the run from a state that depends
    on how long the graph took to connect, and a lockstep run would no longer be
    ``avc sim``'s arithmetic. A real plant does evolve (the ``udp`` driver reports
    the target's live samples).

    ``sim_travel_brake`` (N s/m, default 0 = none): a cart beyond its travel limit
    (``x1_limit``, ``x2_limit``) is braked by viscous damping against the ground,
    as end-stop dampers or a brake would. The real ECP has neither: on a travel
    fault the host commands zero force and the carts coast (30-80 mm past the
    limit in the section 6 scenario), which is why zero force is the default.
    The primary cart's brake is part of the model's damping over the sample; the
    absorber's is a force held over the sample (stable for brake < 2 m2 / h).
    """

    name = "sim"
    synchronous = True
    #: the simulated bench (:data:`avc_ros.core.plant.SIMULATED_PLANT`: disturbance, sensor, integration) and
    #: the travel brake; the model (m1 ... coulomb2) is the context's
    PARAMS = {
        **SIMULATED_PLANT,
        "sim_travel_brake": Param(
            0.0,
            "sim driver: viscous brake (N s/m) on a cart beyond its travel limit; 0 = none (the real ECP coasts)",
            "nonnegative",
        ),
    }

    def on_configure(self, params: dict) -> None:
        self.h = self.sample_period = self.context.sample_period
        bench = {**dataclasses.asdict(self.context.model), **params, "sample_period": self.h}
        compiled.bind(TwoDofPlant.__module__)  # the plant's step compiled (numba imported) at configure, not in the run
        self.plant = scenario.build_plant(bench)
        self.sensor = scenario.build_sensor(bench)
        self.disturbance = self.plant.disturbance
        self.k = 0
        self.t0 = self.plant.t
        self.applied = 0.0
        self.unread = True
        self.measured = None  # (k, Sample): the measurement of sample k, taken once
        self.brake = params["sim_travel_brake"]
        self.limits = self.context.travel_limits
        self.damping = self.plant.p
        self.counters = dict(braked_samples=0)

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
        return self.measure()

    def measure(self) -> Sample:
        """The measurement of the current sample (the sensor is stateful: it measures each sample once).

        The one place the simulated plant is measured: a subclass that changes what is measured (an encoder
        offset, a bias, a fault) overrides this and calls it, and both ``on_read`` and ``on_read_inactive`` see
        the change."""
        if self.measured is None or self.measured[0] != self.k:
            self.measured = (self.k, Sample(self.t, self.sensor.measure(*self.plant.state), self.applied))
        return self.measured[1]

    def on_read_inactive(self) -> Sample:
        """The current sample's measurement, held (time does not pass); zero force is applied now."""
        return dataclasses.replace(self.measure(), applied=0.0)

    def true_disturbance(self) -> float:
        """f(t) at the current sample (N); only a simulation knows it."""
        return self.disturbance.force(self.t)

    def true_state(self) -> CartState:
        """The plant's state at the current sample (the measurement's truth)."""
        return CartState(*self.plant.state)

    def on_write(self, force: float) -> None:
        """Apply u (N) zero-order-hold over [t, t + h] and advance one sample."""
        if self.brake > 0:
            force = self._braked(force)
        self.plant.step(force, self.h)
        self.applied = force
        self.k += 1
        self.unread = True

    def _braked(self, force: float) -> float:
        """The plant's damping and the absorber's force for this sample, with the travel brake."""
        x1, _v1, x2, v2 = self.plant.state
        (l1, l2), b = self.limits, self.brake
        out1, out2 = l1 > 0 and abs(x1) > l1, l2 > 0 and abs(x2) > l2
        self.plant.p = dataclasses.replace(self.damping, c1=self.damping.c1 + b) if out1 else self.damping
        if out1 or out2:
            self.counters["braked_samples"] += 1
        return force - b * v2 if out2 else force

    def on_deactivate(self) -> None:
        self.applied = 0.0
