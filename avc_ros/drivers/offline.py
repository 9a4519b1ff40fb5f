"""A sample-synchronous driver run offline: the plant port of ``avc sim``.

:class:`HostedDriver` puts a driver behind :class:`~avc_ros.drivers.host.HostLoop` (the plant node's
sample and command bookkeeping and its safety limits) and offers it to the core loop
(:func:`avc_ros.core.simulation.run_loop`) as its plant. Per sample it does what the plant node does in
lockstep: observe the driver's new sample (the travel limits checked), accept the controller's force for
it, write the limited force and so advance the plant. So ``avc sim`` runs whichever driver
``plant_node.driver`` selects (``sim``, or a registered one such as an offset or a fault model) with the
limits of the node graph, and a lockstep ``avc run`` computes the same numbers.

Only a driver that advances when written (``synchronous``) runs offline; one on its own clock (``udp``, real
hardware) is refused by :func:`open_driver`.
"""

from __future__ import annotations

import math

from ..core.params import ConfigError
from . import base
from .base import Driver, DriverError
from .host import HostLoop
from .safety import SafetyLimits


def open_driver(plant: dict) -> Driver:
    """The driver ``plant["driver"]`` of the ``plant_node`` section ``plant``, configured with that section and
    active. ConfigError (one line) for an unknown driver, one on its own clock, or one that fails to configure."""
    name = plant["driver"]
    try:
        cls = base.driver_class(name)
    except DriverError as e:
        raise ConfigError(f"node plant_node: {e}") from None
    if not cls.synchronous:
        raise ConfigError(
            f"node plant_node: driver = {name!r} runs on its own clock (real hardware or a remote target); an "
            "offline run needs a sample-synchronous driver such as sim: run this driver with avc run"
        )
    driver = cls()
    try:
        driver.configure(plant)
        driver.activate()
    except DriverError as e:
        driver.shutdown()
        raise ConfigError(f"node plant_node: driver {name!r}: {e}") from None
    return driver


class HostedDriver:
    """An active sample-synchronous ``driver`` behind the plant node's ``limits`` and ``actuation_delay``, as
    the plant port of :func:`avc_ros.core.simulation.run_loop` (see :class:`~avc_ros.core.simulation.DirectPlant`
    for ``read`` and ``write``).

    The true x1 and disturbance come from the driver's :meth:`~avc_ros.drivers.base.Driver.true_state` and
    :meth:`~avc_ros.drivers.base.Driver.true_disturbance` (NaN where it does not know them).
    ``statistics()`` holds the counts of the run (clipped and slewed commands, a travel fault)."""

    def __init__(self, driver: Driver, limits: SafetyLimits, actuation_delay: int = 0):
        self.driver = driver
        self.host = HostLoop(driver, limits, actuation_delay)

    @classmethod
    def from_section(cls, plant: dict) -> HostedDriver:
        """The ``plant_node`` section's driver (:func:`open_driver`) behind that section's limits and delay."""
        return cls(open_driver(plant), SafetyLimits.from_params(plant), plant["actuation_delay"])

    def read(self):
        sample = _read(self.driver)
        host = self.host
        host.observe(sample)
        applied = host.safety.applied if sample.applied is None else sample.applied
        return (sample.t, sample.state, applied, *_truth(self.driver))

    def write(self, u: float) -> None:
        host = self.host
        host.command(u, host.sample_ns)
        host.step()

    def statistics(self) -> dict:
        return self.host.statistics()

    def close(self) -> None:
        """Zero force, the driver shut down."""
        self.host.zero()
        self.driver.shutdown()


class FreeDriver:
    """The uncontrolled companion's port: the ``plant_node`` section's driver at zero force throughout.

    No host loop: at zero force no safety limit changes what is written (a clip, a slew or a latched travel fault
    all give zero), so the driver is written directly; ``read`` and ``write`` as :class:`HostedDriver`'s."""

    def __init__(self, plant: dict):
        self.driver = open_driver(plant)

    def read(self):
        sample = _read(self.driver)
        return (sample.t, sample.state, 0.0, *_truth(self.driver))

    def write(self, u: float) -> None:
        if u != 0.0:
            raise ValueError(f"FreeDriver.write({u!r}): the uncontrolled plant is written zero force only")
        self.driver.write(0.0)

    def statistics(self) -> dict:
        return {"driver": self.driver.name, "driver_state": self.driver.state}

    def close(self) -> None:
        self.driver.shutdown()


def _read(driver: Driver):
    sample = driver.read(0.0)
    if sample is None:
        raise DriverError(
            f"driver {driver.name}: read() gave no sample after a write; a sample-synchronous driver delivers one "
            "new sample per write"
        )
    return sample


def _truth(driver: Driver) -> tuple[float, float]:
    """(true x1 m, true disturbance N) of the driver's last sample, NaN where it does not know them."""
    true, f = driver.true_state(), driver.true_disturbance()
    return (math.nan if true is None else true.x1), (math.nan if f is None else f)
