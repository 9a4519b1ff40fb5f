"""Parameters of every node, and loading of ROS 2 parameter files (no rclpy needed).

One schema serves the nodes (which declare their parameters from it) and the
offline tools (which read the same YAML file). The file is a standard ROS 2
parameter file::

    /**:                      # shared by every node: the model of Table 1
      ros__parameters:
        m1: 10.0
    plant_node:
      ros__parameters:
        disturbance_amplitude: 2.0

A node's effective parameters are the schema defaults, overridden by the
``/**`` section, overridden by the node's own section, overridden by
``--set NODE.PARAM=VALUE`` on the command line.

Two sections grow with a plug-in: ``plant_node`` takes the parameters of the
driver it hosts (``driver``, :data:`avc_ros.drivers.base.Driver.PARAMS`), and
``identifier_node`` those of its estimator (``method``,
:data:`avc_ros.core.estimator.Estimator.PARAMS`). Keys of a registered plug-in
that is not selected are checked against that plug-in's declarations and kept
out of the section.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from . import interfaces as ifc
from .core import flatness, integrals
from .core.params import ConfigError, Param, check_value

WILDCARD = "/**"

__all__ = ["ConfigError", "Param", "SCHEMA", "Config", "load_config", "section_schema", "params_file_text"]
__all__ += ["section_of"]


def _model() -> dict[str, Param]:
    return {
        "m1": Param(10.0, "primary mass (kg), Table 1", "positive"),
        "m2": Param(2.0, "absorber mass (kg), Table 1", "positive"),
        "k1": Param(1000.0, "primary linear stiffness (N/m), Table 1", "positive"),
        "k2": Param(200.0, "absorber linear stiffness (N/m), Table 1", "positive"),
        "k1p": Param(100.0, "primary cubic stiffness (N/m^3), Table 1", "nonnegative"),
        "k2p": Param(50.0, "absorber cubic stiffness (N/m^3), Table 1", "positive"),
    }


def _losses(whose: str) -> dict[str, Param]:
    """Viscous damping and Coulomb friction (:func:`avc_ros.core.plant.coulomb_force`) of ``whose`` model; a
    ``/**`` section (e.g. the file ``avc identify-plant`` writes) sets the plant's, the identifier's and the
    controller's at once."""
    return {
        "c1": Param(0.0, f"primary viscous damping of {whose} model (N s/m)", "nonnegative"),
        "c2": Param(0.0, f"absorber (relative) viscous damping of {whose} model (N s/m)", "nonnegative"),
        "coulomb1": Param(0.0, f"Coulomb friction of the primary cart on its slide, {whose} model (N)", "nonnegative"),
        "coulomb2": Param(0.0, f"Coulomb friction of the absorber cart on its slide, {whose} model (N)", "nonnegative"),
    }


def _graph() -> dict[str, Param]:
    """Shared by the nodes of the graph (set them in the /** section)."""
    return {
        "timing_mode": Param(
            "lockstep",
            "lockstep: the plant waits for each command and publishes /clock; realtime: it ticks on the wall clock",
            "",
            ("lockstep", "realtime"),
        ),
        "executor": Param(
            "events", "rclpy executor: events (rclpy.experimental.EventsExecutor) or single", "", ("events", "single")
        ),
    }


def _sample_period() -> dict[str, Param]:
    return {
        "sample_period": Param(
            0.000884, "servo sample period h (s); the chapter's 0.000884", "positive", low=1e-6, high=1.0
        )
    }


def _actuation_delay() -> dict[str, Param]:
    """Shared by the plant (which delays) and the controller (which compensates): set it in the /** section."""
    return {
        "actuation_delay": Param(
            0,
            "samples between a command and its application: 0 = the command of sample k acts over "
            "[t_k, t_k+1]; 1 = over [t_k+1, t_k+2] (zero force over [t_0, t_1]), and the controller predicts "
            "the state at t_k+1 (a remote controller's budget becomes two sample periods)",
            "nonnegative",
            high=1,
        )
    }


def _force_limit() -> dict[str, Param]:
    return {
        "force_limit": Param(50.0, "|u| is clipped to this (N), by the controller and again by the plant", "positive")
    }


SCHEMA: dict[str, dict[str, Param]] = {
    "plant_node": {
        **_model(),
        **_graph(),
        **_sample_period(),
        **_force_limit(),
        **_actuation_delay(),
        **_losses("the simulated plant's"),
        "duration": Param(
            0.0,
            "simulated time after which the plant node ends the run (s); 0 = never; at most the stamps' range",
            "nonnegative",
            high=ifc.MAX_STAMP_TIME,
        ),
        "command_timeout": Param(
            0.01,
            "realtime: a command older than this (s of sample time) is stale and zero force is applied",
            "positive",
        ),
        "lockstep_timeout": Param(
            5.0, "lockstep: wall time (s) to wait for the command of a sample before ending on a fault", "positive"
        ),
        "wait_for_subscribers": Param(
            2, "the run starts once this many nodes subscribe to the state (and a controller publishes)", "nonnegative"
        ),
        "wait_for_nodes": Param(
            "",
            "comma-separated names of nodes (in the plant's namespace) that must subscribe to the state before the "
            "run starts, besides the count: avc run names its identifier, controller and recorder, so that "
            "another subscriber (ros2 topic echo, a bridge) cannot stand in for one of them",
        ),
        "driver": Param(
            "sim", "the plant's driver: sim, udp, or one registered in the entry-point group avc_ros.drivers"
        ),
        "slew_limit": Param(20000.0, "largest change of the force per second (N/s); 0 = none", "nonnegative"),
        "x1_limit": Param(
            0.05, "|x1| beyond this latches a travel fault: zero force until reset (m); 0 = none", "nonnegative"
        ),
        "x2_limit": Param(0.1, "|x2| beyond this latches a travel fault (m); 0 = none", "nonnegative"),
        "autostart": Param(
            True, "take the lifecycle transitions configure and activate at start-up (avc run does them instead)"
        ),
        "exit_on_fault": Param(
            False,
            "a fault (lockstep timeout, lost target) ends the process with status 3 after on_error (avc run sets "
            "it); false: the node stays up, unconfigured with zero force, until configure and activate. True: once "
            "configured and activated, a requested lifecycle transition is a fault too (zero force, the run ends)",
        ),
        "inactive_state_rate": Param(
            10.0,
            "rate (Hz, wall clock) of the measured state published while inactive (configured, not active), "
            "marked header.frame_id = 'inactive', zero force; 0 = none",
            "nonnegative",
            high=1000.0,
        ),
        "publish_clock": Param(True, "publish /clock with the sample time (use_sim_time for the other nodes)"),
        "clock_period": Param(
            0.01,
            "/clock is published every this many seconds of sample time (s); the stamps carry exact times",
            "positive",
        ),
    },
    "identifier_node": {
        **_model(),
        **_losses("the identifier's"),
        **_graph(),
        **_sample_period(),
        "method": Param(
            "algebraic_ekf",
            "disturbance estimator: algebraic_ekf (the default: the chapter's identifier to acquire, then an "
            "output-error fit and a Kalman filter with the force known), algebraic (section 4, the chapter's alone: "
            "config/chapter.yaml) or one registered in avc_ros.estimators",
        ),
        "niceness": Param(
            5,
            "scheduling niceness the node adds to itself at its first state, yielding the CPU to the "
            "plant -> controller path (its estimate is used one sample later); 0 = none",
            "nonnegative",
        ),
    },
    "controller_node": {
        **_model(),
        **_losses("the controller's"),
        **_graph(),
        **_sample_period(),
        **_force_limit(),
        **_actuation_delay(),
        "scheme": Param(
            "robust",
            "control law: robust (the default: disturbance observers on both carts, velocities from positions, a "
            "resonant refinement; issue 11), chapter (eq. 23, certainty equivalence with the latched estimate: "
            "config/chapter.yaml), excitation (the identification signal of avc identify-plant: no tracking, no "
            "feed-forward) or one registered in avc_ros.control_laws",
        ),
        "zeta": Param(0.7071, "damping ratio of the tracking-error poles, section 6", "positive"),
        "omega_n": Param(10.0, "natural frequency of the tracking-error poles (rad/s), section 6", "positive"),
        "form": Param("state", "controller form: direct state form or via eq. (10)", "", flatness.FORMS),
        "feedforward": Param(True, "use the identified disturbance (certainty equivalence, eq. 23)"),
        "reference_position": Param(0.01, "L-bar of eq. (24) (m)"),
        "reference_start": Param(5.0, "T1 of eq. (24) (s)", "nonnegative"),
        "reference_end": Param(10.0, "T2 of eq. (24) (s)", "positive"),
        "state_timeout": Param(
            0.5, "wall time (s) without a state after which the controller reports it and stops commanding", "positive"
        ),
    },
    "loop_container": {
        "nodes": Param(
            "plant_node,controller_node",
            "comma-separated nodes this process hosts on one executor (plant_node, controller_node, identifier_node)",
        ),
        "executor": _graph()["executor"],
        "timing_mode": _graph()["timing_mode"],
        "realtime_priority": Param(
            50,
            "SCHED_FIFO priority (1-98) the loop process tries in realtime timing mode, as ros2_control's controller "
            "manager does (refused: one line, normal scheduling); 0 = normal scheduling; lockstep never uses it",
            "nonnegative",
            high=98,
        ),
        "cpu_affinity": Param("", "cores the loop process runs on, e.g. 1 or 0,1 or 0-1; empty = any"),
        "lock_memory": Param(
            True, "lock the loop process's pages in memory (mlockall) in realtime timing mode; lockstep never does"
        ),
        "intra_process": Param(
            True,
            "hand messages between the hosted nodes over directly, through the executor, not through the "
            "middleware (as rclcpp's use_intra_process_comms); every message is still published for other "
            "processes",
        ),
    },
    "recorder_node": {
        "output": Param("", "bag directory to create; empty = bags/avc-YYYYmmdd-HHMMSS"),
        "topics": Param(
            ",".join([*ifc.RECORDED_TOPICS, ifc.PARAMETER_EVENTS_TOPIC]),
            "comma-separated topics to record; relative names resolve in the recorder's namespace",
        ),
        "compression": Param("zstd", "chunk compression", "", ("zstd", "lz4", "none")),
        "parameters_file": Param("", "effective parameter file of the run, stored in the bag"),
        "executor": _graph()["executor"],
        "subscribe_last": Param(
            "",
            "subscribe to this topic only once every other recorded topic has a connected publisher (or after "
            "connect_timeout): a publisher that waits for its subscribers then waits for the whole recording",
        ),
        "connect_timeout": Param(10.0, "wall time (s) to wait for the other topics' publishers", "positive"),
        "drain_quiet": Param(
            0.3,
            "after the stop signal, record what still comes until the graph has been quiet this long (s). avc run "
            "stops the recorder after every other node has exited, when nothing more can come: 0.05 there",
            "positive",
        ),
    },
    "replay_node": {
        "bag": Param("", "bag directory or .mcap file to replay"),
        "rate": Param(1.0, "replay speed relative to the recording (2.0 = twice as fast)", "positive"),
        "topics": Param("", "comma-separated topics to replay; empty = all"),
        "remap": Param("", "comma-separated FROM:=TO topic renames"),
        "clock": Param(False, "publish /clock from the recorded times"),
        "clock_period": Param(0.01, "s of recorded time between /clock messages", "positive"),
        "loop": Param(False, "start again at the end, until stopped"),
        "wait_for_subscribers": Param(0, "start once this many nodes subscribe", "nonnegative"),
        "wait_timeout": Param(30.0, "wall time (s) to wait for them before failing", "positive"),
        "into_run": Param(
            False,
            "publish even into a ROS domain an avc run holds (the replay takes over that run's topics); false: "
            "refuse. A free domain is held while replaying, so that no avc run starts into the replay",
        ),
        "lossless": Param(
            False,
            "wait for every reliable reader's acknowledgements every 500 messages, so that a reader that falls "
            "behind slows the replay instead of losing samples (false: the recorded timing, as ros2 bag play)",
        ),
        "executor": _graph()["executor"],
    },
    "live_node": {
        "host": Param("127.0.0.1", "address the Foxglove WebSocket server binds (0.0.0.0 = every interface)"),
        "port": Param(8765, "TCP port of the Foxglove WebSocket server; 0 = any free one", "nonnegative", high=65535),
        "topics": Param(",".join(ifc.GRAPH_TOPICS), "comma-separated topics to serve"),
        "rate_limits": Param(
            "", "comma-separated TOPIC=HZ: at most HZ messages per second of that topic, e.g. /avc/state=100"
        ),
        "backlog": Param(1024, "messages queued per client; a slower client loses its oldest ones", "positive"),
        "time_base": Param(
            "receive",
            "log time of the messages: receive (wall clock) or sample (the sample time, also sent as the "
            "server's time: Foxglove's plots follow it)",
            "",
            ("receive", "sample"),
        ),
        "parameters_file": Param(
            "", "effective parameter file of the run: serves /avc/live/reference (L*, omega, F0); empty = none"
        ),
        "executor": _graph()["executor"],
    },
    "msd": {
        "m": Param(2.2685, "mass (kg), section 2.2", "positive"),
        "c": Param(4.1241, "viscous damping (N s/m), section 2.2", "nonnegative"),
        "k": Param(356.56, "stiffness (N/m), section 2.2", "positive"),
        "step_force": Param(4.0, "step input u (N), Fig. 1", ""),
        "sample_period": Param(0.000884, "sample period (s)", "positive", low=1e-6, high=1.0),
        "duration": Param(1.5, "simulated time (s)", "positive"),
        "window": Param(0.3, "estimates are latched this long after start (s)", "positive"),
        "encoder_counts_per_meter": Param(0.0, "encoder resolution (counts/m); 0 = exact", "nonnegative"),
        "quadrature": Param("product", "integration rule", "", tuple(integrals.RULES)),
        "validity_threshold": Param(1e-3, "relative |det A| below which a sample is invalid", "positive"),
    },
}


#: Sections that /** does not reach: offline scenarios, and the tools' nodes (they are not the graph's).
OFFLINE_SECTIONS = ("msd", "recorder_node", "replay_node", "live_node")

#: Sections whose schema grows with a plug-in: section -> its selector parameter.
PLUGINS = {"plant_node": "driver", "identifier_node": "method", "controller_node": "scheme"}
#: section -> "module:attribute" of the :class:`~avc_ros.core.plugins.Registry` its selector looks up
REGISTRIES = {
    "plant_node": "avc_ros.drivers.base:registry",
    "identifier_node": "avc_ros.core.estimator:registry",
    "controller_node": "avc_ros.core.control:registry",
}


def registry(section: str):
    """The plug-in registry of ``section`` (one of :data:`PLUGINS`)."""
    from .core.plugins import load_target

    return load_target(REGISTRIES[section])


_PLUGIN_PARAMS: dict[tuple, dict[str, Param]] = {}


def plugin_class(section: str, name: str) -> type:
    """The plug-in class ``name`` of ``section``; raises ConfigError naming the registered ones."""
    reg = registry(section)
    try:
        return reg.get(name)
    except reg.error as e:
        raise ConfigError(str(e)) from None


def plugin_params(section: str, name: str) -> dict[str, Param]:
    """The parameters the plug-in ``name`` of ``section`` declares; raises ConfigError for an unknown one, and for
    one whose key collides with another plug-in's (:func:`key_collisions`).

    Remembered per ``sys.path`` (the entry points are looked up there; each look-up scans every installed
    distribution, and loading one configuration asks about fifty times)."""
    import sys

    refused = key_collisions(section).get(name)
    if refused:
        raise ConfigError(refused)
    key = (section, name, tuple(sys.path))
    if key not in _PLUGIN_PARAMS:
        _PLUGIN_PARAMS[key] = dict(plugin_class(section, name).PARAMS)
    return dict(_PLUGIN_PARAMS[key])


def same_meaning(a: Param, b: Param) -> bool:
    """Two declarations of one key mean the same: the same type, default and rule (the wording may differ)."""
    return (a.kind, a.default, a.check, a.choices, a.low, a.high) == (
        b.kind,
        b.default,
        b.check,
        b.choices,
        b.low,
        b.high,
    )


_COLLISIONS: dict[tuple, dict[str, str]] = {}


def key_collisions(section: str) -> dict[str, str]:
    """The plug-ins of ``section`` refused for a key collision: name -> the one-line reason.

    A node's plug-ins share its parameter namespace (a key is ``plant_node.KEY``, as a ros2_control hardware
    component's ``<param>`` names sit in its component). Two plug-ins may declare one key only with the same
    meaning (:func:`same_meaning`): a family shares its keys (the peers' ``peer_*``, the algebraic estimators'
    windows, the simulated bench's). A plug-in that declares a key another one declared first with another
    meaning is refused when it is looked up, naming both, and its keys then count for nothing. The built-ins
    (the classes avc_ros ships, by their entry point's target) come first, so an installed plug-in cannot give a
    built-in's key another meaning; the others in the order of their names. Keys of the node's own schema are
    outside the rule: a plug-in may re-declare one (a weaker actuator's ``force_limit``), and its declaration is
    the one used while it is selected.

    Checked once per ``sys.path`` and section, when the first plug-in of the section is looked up (every
    registered plug-in's ``PARAMS`` is read: 20 ms for the built-ins); a plug-in that cannot be loaded, or whose
    ``PARAMS`` are not all :class:`Param`, is left out here and refused on its own when it is selected."""
    import sys

    key = (section, tuple(sys.path))
    if key not in _COLLISIONS:
        reg = registry(section)
        known = reg.available()
        base = SCHEMA[section]

        def shipped(name: str) -> bool:
            ep = known[name]
            return reg.builtins.get(name) == (ep if isinstance(ep, str) else getattr(ep, "value", None))

        first: dict[str, tuple[str, Param]] = {}
        refused: dict[str, str] = {}
        for name in sorted(known, key=lambda n: (not shipped(n), n)):
            try:
                params = dict(plugin_class(section, name).PARAMS)
            except Exception:  # noqa: BLE001 (a broken third-party plug-in: its own refusal when selected)
                continue
            if not all(isinstance(spec, Param) for spec in params.values()):
                continue
            own = {k: spec for k, spec in params.items() if k not in base}
            clash = next((k for k, spec in own.items() if k in first and not same_meaning(first[k][1], spec)), None)
            if clash is not None:
                spec, (other, was) = own[clash], first[clash]
                refused[name] = (
                    f"{PLUGINS[section]} = {name!r}: its parameter {clash} (default {spec.default!r}, "
                    f"{spec.rule() or 'any value'}) is {other!r}'s with another meaning (default "
                    f"{was.default!r}, {was.rule() or 'any value'}); the plug-ins of {section} share a key only "
                    f"with one meaning: give {name}'s its own name, e.g. {name}_{clash}"
                )
                continue
            for k, spec in own.items():
                first.setdefault(k, (name, spec))
        _COLLISIONS[key] = refused
    return _COLLISIONS[key]


def _registered(section: str) -> list[str]:
    return sorted(registry(section).available()) if section in PLUGINS else []


def section_schema(section: str, plugin: str | None = None) -> dict[str, Param]:
    """The parameters of ``section``: the schema's, plus those of its plug-in (default: the schema's default)."""
    base = SCHEMA[section]
    if section not in PLUGINS:
        return dict(base)
    selector = PLUGINS[section]
    name = base[selector].default if plugin is None else plugin
    return {**base, **plugin_params(section, name)}


def _other_plugin_param(section: str, key: str, where: str) -> Param | None:
    """The declaration of ``key`` by a registered plug-in of ``section`` that is not the selected one."""
    for name in _registered(section):
        try:
            spec = plugin_params(section, name).get(key)
        except ConfigError:
            continue  # a broken third-party plug-in does not stop the others
        if spec is not None:
            return spec
    return None


def _check_syntax(section: str, key: str, value: Any, where: str) -> None:
    """A text parameter with a syntax of its own is read as its node reads it, when it is set: a bad one is a
    ConfigError naming ``where`` (the file or the --set item), before any node starts."""
    if (section, key) == ("live_node", "rate_limits") and value.strip():
        parse_rate_limits(value, where)


def parse_rate_limits(text: str, where: str) -> dict[str, float]:
    """``live_node.rate_limits``: ``"/avc/state=100,/avc/force_command=50"`` -> {topic: Hz}; raises ConfigError
    naming ``where`` and a bad item."""
    out = {}
    for item in (i.strip() for i in text.split(",")):
        if not item:
            continue
        topic, sep, hz = item.rpartition("=")
        try:
            value = float(hz)
        except ValueError:
            value = float("nan")
        if not sep or not topic.strip() or not (value > 0 and value < float("inf")):
            raise ConfigError(f"{where}: rate_limits item {item!r}: expected TOPIC=HZ with HZ > 0, e.g. /avc/state=100")
        out[ifc.absolute(topic.strip())] = value
    return out


class Config:
    """Effective parameters of every section, with where each override came from."""

    def __init__(self, source: str = "<defaults>"):
        self.source = source
        self.values: dict[str, dict[str, Any]] = {}
        for s in SCHEMA:
            self.values[s] = {k: p.default for k, p in section_schema(s).items()}
        #: section -> the values set for keys of a plug-in that is not the selected one (checked by that
        #: plug-in's declaration): kept out of the section, but written to a run's parameter file, and the
        #: simulated bench's keys among them are :meth:`simulated_plant`'s
        self.held: dict[str, dict[str, Any]] = {}

    def section(self, name: str) -> dict[str, Any]:
        return dict(self.values[name])

    def schema(self, section: str) -> dict[str, Param]:
        """The parameters of ``section`` with its currently selected plug-in."""
        selector = PLUGINS.get(section)
        return section_schema(section, self.values[section][selector] if selector else None)

    def _select(self, section: str, name: str, where: str) -> None:
        """Switch the plug-in of ``section`` to ``name``: its parameters join the section at their defaults."""
        try:
            params = plugin_params(section, name)
        except ConfigError as e:
            raise ConfigError(f"{where}: {section}.{e}") from None
        old = self.schema(section)
        base = SCHEMA[section]
        held = self.held.setdefault(section, {})
        kept = {k: v for k, v in self.values[section].items() if k in base}
        previous = {k: v for k, v in self.values[section].items() if k in params and k not in base and k in old}
        held.update({k: v for k, v in self.values[section].items() if k not in base and k not in params})
        kept.update({k: previous.get(k, held.pop(k, p.default)) for k, p in params.items()})
        self.values[section] = kept

    def simulated_plant(self) -> dict[str, Any]:
        """The ``plant_node`` section as a simulation of the plant reads it, whatever the selected driver: the
        section, and the simulated bench's keys (:data:`avc_ros.core.plant.SIMULATED_PLANT`: the disturbance,
        the sensor, the integration) that the selected driver does not declare, as the file set them (or at
        their defaults).

        With the ``sim`` driver this is the section itself. With ``udp`` it is what ``avc ecp-target`` given
        the same file simulates at the far end, and so the truth that ``avc analyze`` and the live view score
        a run against; a real plant has none (its disturbance is whatever it is)."""
        from .core.plant import SIMULATED_PLANT

        plant = dict(self.values["plant_node"])
        held = self.held.get("plant_node", {})
        for k, spec in SIMULATED_PLANT.items():
            plant.setdefault(k, held.get(k, spec.default))
        return plant

    def set(self, section: str, key: str, value: Any, where: str) -> None:
        if section == WILDCARD or section == "all":
            owners = [s for s in SCHEMA if key in self.schema(s) and s not in OFFLINE_SECTIONS]
            # and the sections where only a plug-in that is not selected declares it: held there (simulated_plant)
            holders = [s for s in PLUGINS if s not in owners and _other_plugin_param(s, key, where) is not None]
            if not owners and not holders:
                raise ConfigError(f"{where}: unknown parameter {key!r} in section {WILDCARD}")
            for s in owners + holders:
                self.set(s, key, value, where)
            return
        if section not in SCHEMA:
            raise ConfigError(f"{where}: unknown section {section!r} (known: {WILDCARD}, {', '.join(SCHEMA)})")
        schema = self.schema(section)
        spec = schema.get(key)
        if spec is None:
            other = _other_plugin_param(section, key, where) if section in PLUGINS else None
            if other is None:
                known = ", ".join(sorted(schema))
                raise ConfigError(f"{where}: unknown parameter {section}.{key} (known: {known})")
            # checked, but not this plug-in's: held out of the section (see simulated_plant)
            self.held.setdefault(section, {})[key] = check_value(other, f"{section}.{key}", value, where)
            return
        value = check_value(spec, f"{section}.{key}", value, where)
        _check_syntax(section, key, value, where)
        if PLUGINS.get(section) == key and value != self.values[section][key]:
            self._select(section, value, where)
        self.values[section][key] = value

    def apply(self, entries) -> None:
        """Set ``(section, key, value, where)`` entries: plug-in selectors first, so that the selected
        plug-in's parameters are known whatever the order of the keys in a file."""
        entries = list(entries)
        selectors = set(PLUGINS.values())
        first = [e for e in entries if e[1] in selectors and (PLUGINS.get(e[0]) == e[1] or e[0] in (WILDCARD, "all"))]
        for entry in first + [e for e in entries if e not in first]:
            self.set(*entry)

    def validate_cross(self) -> None:
        """Constraints that involve more than one parameter."""
        c = self.values["controller_node"]
        if not c["reference_end"] > c["reference_start"]:
            raise ConfigError(
                f"{self.source}: controller_node.reference_end = {c['reference_end']!r}: "
                f"must be after reference_start = {c['reference_start']!r}"
            )
        h_plant = self.values["plant_node"]["sample_period"]
        for node in ("identifier_node", "controller_node"):
            h = self.values[node]["sample_period"]
            if h != h_plant:
                raise ConfigError(
                    f"{self.source}: {node}.sample_period = {h!r} differs from plant_node.sample_period = "
                    f"{h_plant!r}; set sample_period once, in the /** section"
                )
        p, c = self.values["plant_node"], self.values["controller_node"]
        if c["actuation_delay"] != p["actuation_delay"]:
            raise ConfigError(
                f"{self.source}: controller_node.actuation_delay = {c['actuation_delay']!r} differs from "
                f"plant_node.actuation_delay = {p['actuation_delay']!r}; set actuation_delay once, in the /** section"
            )
        for section in PLUGINS:
            self.validate_plugin(section)

    def context(self, section: str):
        """The context the selected plug-in of ``section`` is given: its class's ``CONTEXT`` (a
        :class:`~avc_ros.core.plugins.Context`, a driver's :class:`~avc_ros.core.plugins.DriverContext`, a law's
        :class:`~avc_ros.core.control.LawContext`) from the section, whose ``actuation_delay`` is the plant's."""
        cls = plugin_class(section, self.values[section][PLUGINS[section]])
        delay = self.values["plant_node"]["actuation_delay"]
        return cls.CONTEXT.from_section({"actuation_delay": delay, **self.values[section]})

    def validate_plugin(self, section: str) -> None:
        """The selected plug-in's own ``validate`` on its parameters and context; a refusal names the file and
        the section."""
        cls = plugin_class(section, self.values[section][PLUGINS[section]])
        v = self.values[section]
        try:
            cls.validate({k: v[k] for k in cls.PARAMS}, self.context(section))
        except ConfigError as e:
            raise ConfigError(f"{self.source}: {section}.{e}") from None


def section_of(key: str) -> str:
    """The schema section a parameter-file key addresses, as ROS 2 matches node names: ``/**`` (and ``/ns/**``)
    every node; ``plant_node``, ``/plant_node``, ``/**/plant_node`` (any namespace) or ``/lab1/plant_node`` the
    node ``plant_node``."""
    if key == WILDCARD or key.endswith("/**"):
        return WILDCARD
    return key.rsplit("/", 1)[-1] if key.startswith("/") else key


def safe_load(text: str):
    """``yaml.safe_load`` on libyaml's parser where PyYAML has it (as ROS 2's own parameter-file parser): the same
    types, 40x faster on a large file (a 10 MB value: 2.6 s -> 0.07 s)."""
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def read_yaml(path: Path, what: str, kind: str, error: type[Exception]):
    """The YAML document of the file at ``path``, or ``error`` with one line naming the file: it cannot be read
    (``cannot read WHAT``), is not text (``KIND is YAML``) or is not valid YAML (the parser's message on one
    line)."""
    try:
        text = path.read_text()
    except OSError as e:
        raise error(f"{path}: cannot read {what}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file ({kind} is YAML)") from None
    try:
        return safe_load(text)
    except (yaml.YAMLError, RecursionError) as e:
        raise error(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None


def _is_text(section: str, key: str) -> bool:
    """``key`` is a string parameter of ``section`` (of every section that has it, for ``all``)."""
    sections = SCHEMA.values() if section == "all" else [SCHEMA.get(section, {})]
    specs = [sec[key] for sec in sections if key in sec]
    return bool(specs) and all(spec.kind is str for spec in specs)


def override_value(name: str, raw: str):
    """The value of ``--set NAME=RAW``, read as YAML (text that is not YAML stays text). A value nested too
    deeply for the parser (thousands of brackets) is a ConfigError naming the parameter, not a RecursionError."""
    if not raw.strip():
        return raw
    try:
        return safe_load(raw)
    except yaml.YAMLError:
        return raw
    except RecursionError:
        raise ConfigError(f"--set {name}=...: the value is nested too deeply to read ({len(raw)} characters)") from None


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> Config:
    """Read a ROS 2 parameter file (or only the defaults) and apply ``NODE.PARAM=VALUE`` overrides."""
    cfg = Config(str(path) if path else "<defaults>")
    entries = []
    if path is not None:
        path = Path(path)
        data = read_yaml(path, "parameter file", "a parameter file", ConfigError)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of node names to sections")
        # the wildcard first, so that node sections override it
        for key in sorted(data, key=lambda s: section_of(str(s)) != WILDCARD):
            body = data[key]
            section = section_of(str(key))
            if (
                not isinstance(body, dict)
                or set(body) != {"ros__parameters"}
                or not isinstance(body["ros__parameters"], dict)
            ):
                raise ConfigError(f"{path}: section {key!r} must contain exactly one mapping 'ros__parameters'")
            for key, value in body["ros__parameters"].items():
                entries.append((str(section), str(key), value, str(path)))
        cfg.apply(entries)
    entries = []
    for item in overrides:
        name, sep, raw = item.partition("=")
        section, dot, key = name.rpartition(".")
        if not sep or not dot or not key:
            raise ConfigError(
                f"--set {item!r}: expected NODE.PARAM=VALUE, for example plant_node.disturbance_phase=0.5"
            )
        value = override_value(name, raw)
        if not isinstance(value, str) and _is_text(section, key):  # cpu_affinity=1 means the text "1"
            value = raw
        entries.append((section, key, value, f"--set {item}"))
    cfg.apply(entries)
    cfg.validate_cross()
    return cfg


#: The sections that are nodes of the graph (msd is an offline scenario only).
NODE_SECTIONS = ("plant_node", "identifier_node", "controller_node")


def params_file_text(cfg: Config, sections=NODE_SECTIONS) -> str:
    """The effective parameters of ``sections`` as a ROS 2 parameter file, every value explicit. The keys are
    ``/**/NODE``, so that the file still applies when the nodes run in a namespace (``-r __ns:=/lab1``).

    With a driver selected that does not simulate, the simulated bench's values the configuration holds (the
    truth of a udp run against ``avc ecp-target``: :meth:`Config.simulated_plant`) are written in the
    ``plant_node`` section too, so that a recording keeps them. Other plug-ins' held values are not: the file
    is the run's, and loads where only the selected plug-ins are installed."""
    from .core.plant import SIMULATED_PLANT

    bench = {k: v for k, v in cfg.held.get("plant_node", {}).items() if k in SIMULATED_PLANT}
    data = {
        f"{WILDCARD}/{s}": {"ros__parameters": {**cfg.section(s), **(bench if s == "plant_node" else {})}}
        for s in sections
    }
    header = f"# effective parameters written by avc_ros from {cfg.source}\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
