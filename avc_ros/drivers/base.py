"""The hardware interface of the plant node: what every driver (simulated or real) provides.

In the manner of ros2_control's ``hardware_interface::SystemInterface``, a driver
reads the measured state with its sample time and writes the actuator force,
and moves between safe states::

    unconfigured --configure()--> inactive --activate()--> active
    active --deactivate()--> inactive --shutdown()--> finalized

A driver only drives the actuator while active; ``deactivate`` and ``shutdown``
command zero force. Safety limits (force and slew limits, travel limits, the
command watchdog) are not the driver's business: the hosting node applies them
(:class:`avc_ros.drivers.safety.SafeActuator`) to whichever driver it hosts.

Drivers are found by name: the built-in ``sim`` and ``udp``, and any installed
package that registers a class in the entry-point group ``avc_ros.drivers``::

    # pyproject.toml / setup.py of a third-party package
    [project.entry-points."avc_ros.drivers"]
    my_ecp = "my_package.driver:MyEcpDriver"
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ..core.params import ConfigError, Param
from ..core.plugins import Context, DriverContext, Plugin, Registry, own_params
from ..core.state import CartState

ENTRY_POINT_GROUP = "avc_ros.drivers"


class DriverError(Exception):
    """The driver cannot do what was asked (bad configuration, lost target, hardware fault)."""


@dataclass(frozen=True)
class Sample:
    """One measurement of the plant.

    t is the sample time (s) on the driver's clock (the target's sample clock for real
    hardware); ``state`` the cart positions (m) and velocities (m/s, None where the
    hardware does not measure them); ``applied`` the force (N) the actuator was
    applying when the sample was taken, or None if the hardware does not report it.
    """

    t: float
    state: CartState
    applied: float | None = None

    @property
    def x1(self) -> float:
        return self.state.x1

    @property
    def x2(self) -> float:
        return self.state.x2

    @property
    def v1(self) -> float | None:
        return self.state.v1

    @property
    def v2(self) -> float | None:
        return self.state.v2


class Driver(Plugin):
    """Base class of the drivers; subclasses implement the hooks.

    Attributes a subclass sets in ``configure``: ``sample_period`` (s, the declared
    rate), and ``synchronous``: True if the plant advances only when written (a
    simulation, which then supports the lockstep mode), False if it runs on its own
    clock (real hardware). ``counters`` holds the driver's fault and traffic counts,
    reported in the host's diagnostics.
    """

    name = "driver"
    CONTEXT = DriverContext
    synchronous = False
    #: The driver's own parameters (name -> Param), declared on the plant node next to its schema and
    #: set in the ``plant_node`` section of a parameter file; ``on_configure`` receives these alone.
    PARAMS: ClassVar[dict[str, Param]] = {}

    @classmethod
    def validate(cls, params: dict, context: Context) -> None:
        """Refuses the one-sample actuation delay for a driver on its own clock (``synchronous`` False): there
        the target decides when a force acts. A subclass that overrides this calls it too."""
        if context.actuation_delay and not cls.synchronous:
            raise ConfigError(
                f"actuation_delay = {context.actuation_delay!r}: driver {cls.name!r} runs on its own clock, "
                "where the target decides when a force acts; the delay mode needs a sample-synchronous driver (sim)"
            )

    def __init__(self):
        self.state = "unconfigured"
        self.sample_period = 0.0
        self.counters: dict[str, int] = {}
        self.context: DriverContext | None = None

    # -- lifecycle (the host calls these; they call the hooks) --------------------------------
    def configure(self, section: dict) -> None:
        """Open the hardware for the plant node's ``section`` (its effective parameters); raises DriverError.

        The driver is handed only its own parameters (every key of :attr:`PARAMS`, at its default where the
        section lacks it) and :attr:`context` (a :class:`DriverContext`: the sample period, the model and the
        limits), as ros2_control hands a hardware component its own ``<param>`` map."""
        self._expect("configure", "unconfigured", "inactive")
        self.context = self.CONTEXT.from_section(section)
        self.on_configure(own_params(type(self), section))
        if not self.sample_period > 0:
            raise DriverError(f"driver {self.name}: configure() did not declare a positive sample_period")
        self.state = "inactive"

    def activate(self) -> None:
        self._expect("activate", "inactive")
        self.on_activate()
        self.state = "active"

    def deactivate(self) -> None:
        """Zero force, actuator disabled."""
        if self.state == "active":
            self.on_deactivate()
            self.state = "inactive"

    def shutdown(self) -> None:
        """Zero force, hardware released; idempotent."""
        if self.state == "active":
            self.deactivate()
        if self.state != "finalized":
            self.on_shutdown()
            self.state = "finalized"

    def read(self, timeout: float) -> Sample | None:
        """The next new sample, waiting up to ``timeout`` s; None if none arrived (never a stale one again)."""
        if self.state not in ("inactive", "active"):
            raise DriverError(f"driver {self.name}: read() while {self.state}")
        return self.on_read(timeout)

    def read_inactive(self) -> Sample | None:
        """While inactive (actuator off, zero force): the newest measurement, for the host's low-rate state
        (``inactive_state_rate``); None if there is none new. Never waits; raises DriverError if the hardware
        cannot be read. Not a loop sample: the host does not observe it (no sample count, no travel check)."""
        if self.state != "inactive":
            raise DriverError(f"driver {self.name}: read_inactive() while {self.state}")
        return self.on_read_inactive()

    def write(self, force: float) -> None:
        """Apply ``force`` (N, already limited by the host) from the last sample read on; only while active."""
        if self.state != "active":
            raise DriverError(f"driver {self.name}: write() while {self.state}")
        self.on_write(force)

    def true_disturbance(self) -> float | None:
        """The disturbance force (N) at the last sample, where the driver knows it (a simulation); else None."""
        return None

    def true_state(self) -> CartState | None:
        """The true state of the carts at the last sample, where the driver knows it (a simulation, whose
        measurement may be quantized, noisy or offset); else None. ``avc sim`` scores the run on it."""
        return None

    def _expect(self, action: str, *states: str) -> None:
        if self.state not in states:
            raise DriverError(f"driver {self.name}: cannot {action} while {self.state}")

    # -- hooks: what a driver implements ------------------------------------------------------
    def on_configure(self, params: dict) -> None:
        """Open the hardware; set ``sample_period`` (s; ``self.context.sample_period`` is the node's).

        ``params`` holds this driver's ``PARAMS`` alone, already checked; ``self.context`` the rest it may
        use (:class:`DriverContext`). ``synchronous`` is a class attribute (True for a simulation, which
        advances only when written). Raise DriverError with a message naming the parameter or the fault.
        """
        raise NotImplementedError

    def on_activate(self) -> None:
        """Enable the actuator (the host writes zero force until the first command)."""

    def on_deactivate(self) -> None:
        """Command zero force and disable the actuator; must not fail silently."""
        raise NotImplementedError

    def on_shutdown(self) -> None:
        """Release the hardware (sockets, devices)."""

    def on_read(self, timeout: float) -> Sample | None:
        """The next sample not delivered before, waiting up to ``timeout`` s; None if there is none.

        Never return an old sample again: the host treats every sample as new.
        """
        raise NotImplementedError

    def on_write(self, force: float) -> None:
        """Apply ``force`` (N), already limited by the host, from the last sample read on."""
        raise NotImplementedError

    #: on_read_inactive's bound on the samples taken per call (a driver whose every read is new)
    INACTIVE_READ_LIMIT = 100_000

    def on_read_inactive(self) -> Sample | None:
        """The newest sample while inactive. By default every waiting sample is taken (``on_read(0)``) and the
        newest returned; a driver that cannot read while inactive raises DriverError, one whose time does not
        pass while inactive (a simulation) overrides it."""
        newest = None
        for _ in range(self.INACTIVE_READ_LIMIT):
            s = self.on_read(0.0)
            if s is None:
                break
            newest = s
        return newest


#: The drivers registered in ``avc_ros.drivers``.
registry = Registry(ENTRY_POINT_GROUP, "driver", "driver", Driver, DriverError)
#: The built-in drivers (``driver`` -> "module:Class"), :data:`avc_ros.core.plugins.BUILTINS`' entry.
BUILTINS = registry.builtins


def available() -> dict[str, object]:
    """name -> entry point (or "module:Class") of every registered driver."""
    return registry.available()


def driver_class(name: str) -> type[Driver]:
    """The class registered as ``name``; raises DriverError naming the known ones."""
    return registry.get(name)


def load(name: str) -> Driver:
    """A new, unconfigured driver registered under ``name``; raises DriverError naming the known ones."""
    return driver_class(name)()
