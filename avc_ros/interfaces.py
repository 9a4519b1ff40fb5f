"""The graph's contract in code: topic names and types, frames, the estimate's fields, exit statuses.

Needs no rclpy, so that the nodes, the recorder, the offline analysis, ``avc run``
and the launch file share one definition. docs/interfaces.md explains it (units,
QoS, timing, faults); this module is its single source in code.
"""

from __future__ import annotations

import struct

from .core.estimator import STAGES as STAGES
from .core.state import CartState

# -- topics: relative names, so that a namespace (``--ros-args -r __ns:=/lab1``) moves the whole graph ---------
STATE_TOPIC = "avc/state"  # sensor_msgs/JointState, plant -> identifier, controller
COMMAND_TOPIC = "avc/force_command"  # geometry_msgs/WrenchStamped, controller -> plant
DISTURBANCE_TOPIC = "avc/disturbance_true"  # geometry_msgs/WrenchStamped, simulated plant only
ESTIMATE_TOPIC = "avc/harmonic_estimate"  # std_msgs/Float64MultiArray, identifier -> controller
DISTURBANCE_ESTIMATE_TOPIC = "avc/disturbance_estimate"  # geometry_msgs/WrenchStamped, identifier: f_e(t)
LATENCY_TOPIC = "avc/loop_latency"  # std_msgs/Float64MultiArray, plant: per-sample loop latency (LATENCY_FIELDS)
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"

STATE_TYPE = "sensor_msgs/msg/JointState"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
ESTIMATE_TYPE = "std_msgs/msg/Float64MultiArray"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
#: every node's parameter changes (rclpy publishes them); recorded, so that a run's bag says what was set
PARAMETER_EVENTS_TOPIC = "/parameter_events"
PARAMETER_EVENT_TYPE = "rcl_interfaces/msg/ParameterEvent"


#: The environment variable ``avc run`` sets for its processes: an id unique to the run. Every node's
#: diagnostics carry it (``run_id``, with ``process``: host and pid), and the recorder stores it in the bag
#: (metadata :data:`RUN_METADATA`), so that the analysis tells the run's own plant from a second source of
#: ``avc_ros: plant_node`` statuses (a replay into the run's domain, a foreign plant).
RUN_ID_ENV = "AVC_RUN_ID"
RUN_METADATA = "avc_run"


def absolute(topic: str, namespace: str = "/") -> str:
    """A topic name resolved in ``namespace`` (a relative name gets the namespace; an absolute one is kept)."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}"


#: The graph's recorded topics (names as the nodes use them) and their types.
RECORDED_TOPICS = {
    STATE_TOPIC: STATE_TYPE,
    COMMAND_TOPIC: WRENCH_TYPE,
    DISTURBANCE_TOPIC: WRENCH_TYPE,
    ESTIMATE_TOPIC: ESTIMATE_TYPE,
    DISTURBANCE_ESTIMATE_TOPIC: WRENCH_TYPE,
    DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE,
    LATENCY_TOPIC: ESTIMATE_TYPE,
}
#: The same, resolved in the root namespace (as a bag of a graph in the root namespace holds them).
GRAPH_TOPICS = {absolute(name): msgtype for name, msgtype in RECORDED_TOPICS.items()}
#: Topics whose publishers offer TRANSIENT_LOCAL (all of the graph's): the recorder asks for it on these, so that
#: what was published before it matched a publisher is recorded too.
LATCHED_TOPICS = frozenset(GRAPH_TOPICS)
#: Types whose CDR payload begins with a builtin_interfaces/Time stamp (header first, or the time itself).
STAMPED_TYPES = frozenset({STATE_TYPE, WRENCH_TYPE, DIAGNOSTICS_TYPE, CLOCK_TYPE})

# -- message contents ---------------------------------------------------------------------------------------
#: JointState.name of the two carts, in this order.
JOINT_NAMES = ("primary_cart", "absorber_cart")
#: frame_id of the force messages: the absorber actuator acts between the carts, the disturbance on the primary.
FORCE_FRAME = "absorber_cart"
DISTURBANCE_FRAME = "primary_cart"
#: header.frame_id of a state the plant publishes while it is not actuating (the node inactive: configured but not
#: active, also after a deactivation): the measured state at a low rate
#: (``inactive_state_rate``), zero force applied. Not a loop sample: the identifier does not integrate it, the
#: controller does not answer it, the analysis leaves it out of the run's series. Loop samples have frame_id "".
INACTIVE_STATE_FRAME = "inactive"
_INACTIVE_FRAME_CDR = {
    little: struct.pack("<I" if little else ">I", len(INACTIVE_STATE_FRAME) + 1) + INACTIVE_STATE_FRAME.encode() + b"\0"
    for little in (True, False)
}


def is_inactive_state(cdr: bytes) -> bool:
    """Whether a serialized state (JointState CDR) is marked as not actuating (:data:`INACTIVE_STATE_FRAME`).

    The header's frame_id follows the stamp: its length at byte 12, its characters from byte 16."""
    want = _INACTIVE_FRAME_CDR[len(cdr) > 1 and cdr[1] == 1]
    return cdr[12 : 12 + len(want)] == want


#: Fields of the harmonic estimate (Float64MultiArray.data), in order; the layout's one dimension is labelled
#: with them, comma-separated. Times in s, omega in rad/s, forces in N, phase in rad.
ESTIMATE_FIELDS = (
    "t",  # sample time the estimate answers (the state stamp, s)
    "omega_e",  # current best omega (rad/s)
    "amplitude_e",  # current best F0 (N)
    "phase_e",  # current best phase at t = 0 (rad)
    "running_valid",  # 1 if this sample's running estimate was valid, else 0
    "stage",  # index in STAGES: 0 waiting, 1 frequency, 2 amplitude, 3 locked, 4 tracking
    "latched",  # 1 if a latched estimate exists (the controller's feed-forward), else 0
    "latched_omega",  # latched f_e(t) = a sin(omega (t - t_ref)) + b cos(omega (t - t_ref)); zeros if none
    "latched_a",
    "latched_b",
    "latched_t_ref",
    "restarts",  # identification restarts so far
)

#: Fields of the loop-latency message (Float64MultiArray.data), repeated per sample, a batch about every 0.1 s:
#: the sample time (s, the state's stamp) and the plant's own measurement (s, monotonic clock) from the
#: publication of that state to the arrival of the command stamped with it.
LATENCY_FIELDS = ("t", "latency")

#: The state message's numbers in wire (CDR) order: JointState keeps positions, velocities and efforts in three
#: arrays. ``effort`` is [0, applied]: the force (N) the actuator between the carts was applying at the sample.
STATE_WIRE_FIELDS = ("position[0]", "position[1]", "velocity[0]", "velocity[1]", "effort[0]", "effort[1]")


def state_wire_values(state: CartState, applied: float) -> tuple[float, ...]:
    """The state message's numbers in :data:`STATE_WIRE_FIELDS` order (a missing velocity is sent as 0)."""
    s = state.with_velocities()
    return (s.x1, s.x2, s.v1, s.v2, 0.0, applied)


def state_from_wire(values) -> tuple[CartState, float]:
    """(state, applied force) from the numbers in :data:`STATE_WIRE_FIELDS` order."""
    x1, x2, v1, v2, _e0, applied = values
    return CartState(x1, v1, x2, v2), applied


#: s: the latest sample time a message stamp holds (builtin_interfaces/Time.sec is an int32); a run must end
#: before it (``avc run --duration``, ``plant_node.duration``)
MAX_STAMP_TIME = 2**31 - 1


# -- exit statuses of the nodes and of ``avc`` ----------------------------------------------------------------
EXIT_OK = 0
EXIT_FAILURE = 1  # avc run: a node died or the run did not complete
EXIT_USAGE = 2  # a user mistake: invalid parameters, a bad path, an unreadable file
EXIT_FAULT = 3  # the run ended on a fault (a watchdog fired, a peer vanished); avc run: it completed with faults
#                (metrics.json "faults": a travel fault, a command-watchdog zero, refused or rejected commands, a
#                second command publisher, refused udp states)
EXIT_INTERRUPTED = 130  # Ctrl-C
