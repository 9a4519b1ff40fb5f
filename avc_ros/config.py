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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

WILDCARD = "/**"


class ConfigError(Exception):
    """A user mistake in a parameter file or an override; the message names file, key and value."""


@dataclass(frozen=True)
class Param:
    """One parameter: its default (which fixes its type), unit and constraint."""

    default: Any
    description: str
    check: str = ""  # "positive", "nonnegative", or "" (any finite value)
    choices: tuple = ()

    @property
    def kind(self) -> type:
        return type(self.default)


def _model() -> dict[str, Param]:
    return {
        "m1": Param(10.0, "primary mass (kg), Table 1", "positive"),
        "m2": Param(2.0, "absorber mass (kg), Table 1", "positive"),
        "k1": Param(1000.0, "primary linear stiffness (N/m), Table 1", "positive"),
        "k2": Param(200.0, "absorber linear stiffness (N/m), Table 1", "positive"),
        "k1p": Param(100.0, "primary cubic stiffness (N/m^3), Table 1", "nonnegative"),
        "k2p": Param(50.0, "absorber cubic stiffness (N/m^3), Table 1", "positive"),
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
    return {"sample_period": Param(0.000884, "servo sample period h (s); the chapter's 0.000884", "positive")}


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
        "c1": Param(0.0, "primary viscous damping of the simulated plant (N s/m)", "nonnegative"),
        "c2": Param(0.0, "absorber (relative) viscous damping of the simulated plant (N s/m)", "nonnegative"),
        "disturbance_amplitude": Param(2.0, "F0 of f = F0 sin(omega t + phase) (N), section 6", "nonnegative"),
        "disturbance_frequency": Param(12.0, "omega of the disturbance (rad/s), section 6", "nonnegative"),
        "disturbance_phase": Param(0.0, "phase of the disturbance at t = 0 (rad)"),
        "integration_substeps": Param(1, "RK4 steps per sample period", "positive"),
        "encoder_counts_per_meter": Param(0.0, "encoder resolution (counts/m); 0 = exact positions", "nonnegative"),
        "position_noise_std": Param(0.0, "Gaussian position noise (m)", "nonnegative"),
        "velocity_from_positions": Param(False, "velocities differenced from measured positions, as on the ECP"),
        "velocity_filter_cutoff": Param(0.0, "low-pass corner on differenced velocity (Hz); 0 = none", "nonnegative"),
        "noise_seed": Param(0, "seed of the position noise", "nonnegative"),
        "duration": Param(0.0, "simulated time after which the plant node ends the run (s); 0 = never", "nonnegative"),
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
        "driver": Param(
            "sim", "the plant's driver: sim, udp, or one registered in the entry-point group avc_ros.drivers"
        ),
        "slew_limit": Param(20000.0, "largest change of the force per second (N/s); 0 = none", "nonnegative"),
        "x1_limit": Param(
            0.05, "|x1| beyond this latches a travel fault: zero force until reset (m); 0 = none", "nonnegative"
        ),
        "x2_limit": Param(0.1, "|x2| beyond this latches a travel fault (m); 0 = none", "nonnegative"),
        "udp_target_host": Param("127.0.0.1", "udp driver: the real-time target's address (loopback only)"),
        "udp_target_port": Param(47101, "udp driver: the target's UDP port", "positive"),
        "udp_local_port": Param(47100, "udp driver: this node's UDP port, where the target sends states", "positive"),
        "udp_force_gain": Param(1.0, "udp driver: target force units per N", "positive"),
        "udp_timeout": Param(0.1, "udp driver: no state packet for this long (s) is a fault", "positive"),
        "autostart": Param(
            True, "take the lifecycle transitions configure and activate at start-up (avc run does them instead)"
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
        **_graph(),
        **_sample_period(),
        "form": Param(
            "position", "eq. (19) from positions only, or the chapter's velocity form", "", ("position", "velocity")
        ),
        "estimator": Param(
            "least_squares",
            "omega and F0 from all samples so far, or eq. (19) at the newest",
            "",
            ("least_squares", "pointwise"),
        ),
        "weight_power": Param(5, "n = N of eq. (17); 0 = the form's minimum", "nonnegative"),
        "quadrature": Param("product", "integration rule", "", ("product", "simpson", "trapezoidal")),
        "interpolation_degree": Param(5, "degree of the product rule's interpolation (1..7)", "positive"),
        "start_time": Param(0.0, "time of the first sample used (s)", "nonnegative"),
        "frequency_window": Param(0.2, "omega is latched this long after start (s), delta_0", "positive"),
        "amplitude_window": Param(0.1, "F0 and phase are latched this long after omega (s)", "positive"),
        "validity_threshold": Param(1e-3, "relative denominator size below which a sample is invalid", "positive"),
        "restart_period": Param(0.0, "re-identify every this many seconds (s); 0 = never", "nonnegative"),
        "omega_min": Param(0.1, "smallest plausible omega (rad/s)", "positive"),
        "omega_max": Param(1000.0, "largest plausible omega (rad/s)", "positive"),
        "gap_fill": Param(
            10, "missing samples (lost packets) filled by linear interpolation; longer gaps restart", "nonnegative"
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
        **_graph(),
        **_force_limit(),
        "zeta": Param(0.7071, "damping ratio of the tracking-error poles, section 6", "positive"),
        "omega_n": Param(10.0, "natural frequency of the tracking-error poles (rad/s), section 6", "positive"),
        "form": Param("state", "controller form: direct state form or via eq. (10)", "", ("state", "flat")),
        "feedforward": Param(True, "use the identified disturbance (certainty equivalence, eq. 23)"),
        "reference_position": Param(0.01, "L-bar of eq. (24) (m)"),
        "reference_start": Param(5.0, "T1 of eq. (24) (s)", "nonnegative"),
        "reference_end": Param(10.0, "T2 of eq. (24) (s)", "positive"),
        "state_timeout": Param(
            0.5, "wall time (s) without a state after which the controller reports it and stops commanding", "positive"
        ),
    },
    "msd": {
        "m": Param(2.2685, "mass (kg), section 2.2", "positive"),
        "c": Param(4.1241, "viscous damping (N s/m), section 2.2", "nonnegative"),
        "k": Param(356.56, "stiffness (N/m), section 2.2", "positive"),
        "step_force": Param(4.0, "step input u (N), Fig. 1", ""),
        "sample_period": Param(0.000884, "sample period (s)", "positive"),
        "duration": Param(1.5, "simulated time (s)", "positive"),
        "window": Param(0.3, "estimates are latched this long after start (s)", "positive"),
        "encoder_counts_per_meter": Param(0.0, "encoder resolution (counts/m); 0 = exact", "nonnegative"),
        "quadrature": Param("product", "integration rule", "", ("product", "simpson", "trapezoidal")),
        "validity_threshold": Param(1e-3, "relative |det A| below which a sample is invalid", "positive"),
    },
}


def _check(section: str, key: str, value: Any, where: str) -> Any:
    """Validate one value against the schema; return it converted (int -> float where a float is expected)."""
    spec = SCHEMA[section].get(key)
    if spec is None:
        known = ", ".join(sorted(SCHEMA[section]))
        raise ConfigError(f"{where}: unknown parameter {section}.{key} (known: {known})")
    kind = spec.kind
    label = f"{where}: {section}.{key} = {value!r}"
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string")
        if spec.choices and value not in spec.choices:
            raise ConfigError(f"{label}: expected one of {', '.join(spec.choices)}")
        return value
    if isinstance(value, str):  # ROS reads 1e-3 as a double; PyYAML leaves it a string
        try:
            value = float(value) if kind is float else int(value)
        except ValueError:
            raise ConfigError(f"{label}: expected a number") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{label}: expected a number")
    if kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(f"{label}: expected an integer")
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{label}: must be finite")
    if spec.check == "positive" and not value > 0:
        raise ConfigError(f"{label}: must be > 0")
    if spec.check == "nonnegative" and not value >= 0:
        raise ConfigError(f"{label}: must be >= 0")
    return value


class Config:
    """Effective parameters of every section, with where each override came from."""

    def __init__(self, source: str = "<defaults>"):
        self.source = source
        self.values: dict[str, dict[str, Any]] = {s: {k: p.default for k, p in ps.items()} for s, ps in SCHEMA.items()}

    def section(self, name: str) -> dict[str, Any]:
        return dict(self.values[name])

    def set(self, section: str, key: str, value: Any, where: str) -> None:
        if section == WILDCARD or section == "all":
            owners = [s for s, ps in SCHEMA.items() if key in ps and s != "msd"]
            if not owners:
                raise ConfigError(f"{where}: unknown parameter {key!r} in section {WILDCARD}")
            for s in owners:
                self.values[s][key] = _check(s, key, value, where)
            return
        if section not in SCHEMA:
            raise ConfigError(f"{where}: unknown section {section!r} (known: {WILDCARD}, {', '.join(SCHEMA)})")
        self.values[section][key] = _check(section, key, value, where)

    def validate_cross(self) -> None:
        """Constraints that involve more than one parameter."""
        c = self.values["controller_node"]
        if not c["reference_end"] > c["reference_start"]:
            raise ConfigError(
                f"{self.source}: controller_node.reference_end = {c['reference_end']!r}: "
                f"must be after reference_start = {c['reference_start']!r}"
            )
        i = self.values["identifier_node"]
        if not i["omega_max"] > i["omega_min"]:
            raise ConfigError(f"{self.source}: identifier_node.omega_max = {i['omega_max']!r}: must exceed omega_min")
        if not 1 <= i["interpolation_degree"] <= 7:
            raise ConfigError(
                f"{self.source}: identifier_node.interpolation_degree = {i['interpolation_degree']!r}: must be 1..7"
            )
        h_plant, h_ident = self.values["plant_node"]["sample_period"], i["sample_period"]
        if h_plant != h_ident:
            raise ConfigError(
                f"{self.source}: identifier_node.sample_period = {h_ident!r} differs from plant_node.sample_period = "
                f"{h_plant!r}; set sample_period once, in the /** section"
            )
        minimum = 4 if i["form"] == "position" else 3
        if i["weight_power"] and i["weight_power"] < minimum:
            raise ConfigError(
                f"{self.source}: identifier_node.weight_power = {i['weight_power']!r}: "
                f"the {i['form']} form needs at least {minimum} (or 0 for that minimum)"
            )


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> Config:
    """Read a ROS 2 parameter file (or only the defaults) and apply ``NODE.PARAM=VALUE`` overrides."""
    cfg = Config(str(path) if path else "<defaults>")
    if path is not None:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ConfigError(f"{path}: cannot read parameter file: {e.strerror}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML: {e}") from None
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of node names to sections")
        # the wildcard first, so that node sections override it
        for section in sorted(data, key=lambda s: s != WILDCARD):
            body = data[section]
            if (
                not isinstance(body, dict)
                or set(body) != {"ros__parameters"}
                or not isinstance(body["ros__parameters"], dict)
            ):
                raise ConfigError(f"{path}: section {section!r} must contain exactly one mapping 'ros__parameters'")
            for key, value in body["ros__parameters"].items():
                cfg.set(str(section), str(key), value, str(path))
    for item in overrides:
        name, sep, raw = item.partition("=")
        section, dot, key = name.rpartition(".")
        if not sep or not dot or not key:
            raise ConfigError(
                f"--set {item!r}: expected NODE.PARAM=VALUE, for example plant_node.disturbance_phase=0.5"
            )
        try:
            value = yaml.safe_load(raw) if raw.strip() else raw
        except yaml.YAMLError:
            value = raw
        cfg.set(section, key, value, f"--set {item}")
    cfg.validate_cross()
    return cfg


#: The sections that are nodes of the graph (msd is an offline scenario only).
NODE_SECTIONS = ("plant_node", "identifier_node", "controller_node")


def params_file_text(cfg: Config, sections=NODE_SECTIONS) -> str:
    """The effective parameters of ``sections`` as a ROS 2 parameter file, every value explicit."""
    data = {s: {"ros__parameters": cfg.section(s)} for s in sections}
    header = f"# effective parameters written by avc_ros from {cfg.source}\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
