"""``avc run``: the node graph as separate processes, started, watched and stopped.

The recorder, the identifier, the controller and the plant each run as
``python -m avc_ros.nodes.<node>`` with one effective parameter file (written
to the output directory), the same file ``ros2 run ... --params-file`` takes.
The plant is a managed node: ``avc run`` takes it through configure and
activate (as ``ros2 lifecycle set`` would); it starts the loop once the others
subscribe, and ends it after its ``duration``; then the others are stopped with SIGINT (the recorder finalises
the bag) and the recording is analysed. A node that exits early, a run that
does not finish in time, or Ctrl-C stops every process and ends non-zero.
"""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import interfaces as ifc
from .config import Config, params_file_text

NODES = ("recorder_node", "identifier_node", "controller_node", "plant_node")


class GraphError(Exception):
    """The graph did not complete: a node died, a watchdog fired or the run timed out."""


@dataclass
class GraphRun:
    out: Path
    bag: Path
    wall_time: float = 0.0
    statuses: dict = field(default_factory=dict)
    cpu_seconds: dict = field(default_factory=dict)  # user + system CPU of the nodes but the plant (Linux)
    logs: dict = field(default_factory=dict)


def node_command(node: str, params_file: Path, extra: list[str] = ()) -> list[str]:
    return [sys.executable, "-m", f"avc_ros.nodes.{node}", "--ros-args", "--params-file", str(params_file), *extra]


def graph_environment() -> dict:
    """The children's environment: discovery on this machine unless the user chose otherwise."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _stop(procs: dict[str, subprocess.Popen], names, grace: float = 5.0) -> None:
    """SIGINT ``names`` (those still running), wait up to ``grace`` s, then SIGKILL."""
    live = [n for n in names if procs.get(n) is not None and procs[n].poll() is None]
    for n in live:
        procs[n].send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for n in live:
        try:
            procs[n].wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            procs[n].kill()
            procs[n].wait()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time (s) of a live process, from /proc (None where unavailable)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


def run_graph(
    cfg: Config,
    out: Path,
    bag_path: Path,
    timeout: float,
    progress=None,
    live_port: int | None = None,
    place: dict[str, str] | None = None,
) -> GraphRun:
    """Run the configured scenario through the node graph; raises GraphError when it does not complete.

    ``live_port``: also run ``live_node``, serving the graph to Foxglove on that port (see avc_ros.live).
    ``place``: node -> network namespace to start it in (``ip netns exec NS``; the others start where
    ``avc run`` runs, which also takes the plant through its lifecycle, so it must reach the plant)."""
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    # the plant's settings for the graph go into the file: a ``-p`` override on the command line would not beat
    # the file's plant_node section (ROS 2 gives a node's own section precedence over ``-p``, which is ``/**``)
    cfg = copy.deepcopy(cfg)
    # identifier, controller and recorder (and the live node, so that it cannot stand in for the recorder)
    cfg.set("plant_node", "wait_for_subscribers", 3 if live_port is None else 4, "avc run")
    cfg.set("plant_node", "autostart", False, "avc run")  # avc run performs configure and activate
    params = out / "params.yaml"
    params.write_text(params_file_text(cfg))
    run = GraphRun(out, bag_path)
    lockstep = cfg.section("plant_node")["timing_mode"] == "lockstep"
    sim_time = ["-p", "use_sim_time:=true"] if lockstep else []
    extra = {
        # the plant starts once the recorder takes the state, and the recorder takes it once it is connected to
        # every other publisher: nothing is published before the recording can hold it
        "recorder_node": [
            "-p",
            f"output:={bag_path}",
            "-p",
            f"parameters_file:={params}",
            "-p",
            f"subscribe_last:={ifc.absolute(ifc.STATE_TOPIC)}",
        ],
        "identifier_node": sim_time,
        "controller_node": sim_time,
        "plant_node": [],
    }
    nodes = NODES
    if live_port is not None:  # its own file: a -p would not beat the file's live_node section
        nodes = ("live_node", *NODES)
        cfg.set("live_node", "port", live_port, "avc run --live-port")
        cfg.set("live_node", "parameters_file", str(params), "avc run")
        live_params = out / "live_params.yaml"
        live_params.write_text(params_file_text(cfg, ("live_node",)))
        extra["live_node"] = ["--params-file", str(live_params)]
    env = graph_environment()
    procs: dict[str, subprocess.Popen] = {}
    handles = {}
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    start = time.monotonic()
    try:
        for node in nodes:
            run.logs[node] = logs / f"{node}.log"
            handles[node] = open(run.logs[node], "w")  # closed below
            prefix = ["ip", "netns", "exec", place[node]] if place and node in place else []
            procs[node] = subprocess.Popen(
                prefix + node_command(node, params, extra[node]),
                stdout=handles[node],
                stderr=subprocess.STDOUT,
                env=env,
            )
        plant = procs["plant_node"]
        from .nodes.lifecycle_client import LifecycleError, bring_up

        try:  # the plant is a managed node: configure (opens the driver), activate (the run may start)
            bring_up("plant_node", lambda: all(p.poll() is None for p in procs.values()), timeout)
        except LifecycleError as e:
            dead = [n for n, p in procs.items() if p.poll() is not None]
            tail = "".join(f"\n{n} exited with status {procs[n].returncode}:\n{_tail(run.logs[n])}" for n in dead)
            raise GraphError(f"{e}{tail}") from None
        while True:
            status = plant.poll()
            if status is not None:
                break
            for node, proc in procs.items():
                if node != "plant_node" and proc.poll() is not None:
                    raise GraphError(
                        f"{node} exited with status {proc.returncode} before the run finished:\n{_tail(run.logs[node])}"
                    )
            if time.monotonic() - start > timeout:
                raise GraphError(f"the run did not finish within {timeout:.0f} s of wall time")
            if progress is not None:
                progress(time.monotonic() - start)
            time.sleep(0.05)
        run.wall_time = time.monotonic() - start
        # the plant has exited (it reports its own CPU time in its final diagnostics); the others are sampled now
        run.cpu_seconds = {n: cpu_seconds(p.pid) for n, p in procs.items() if n != "plant_node"}
        if status != 0:
            raise GraphError(f"plant_node ended with status {status}:\n{_tail(run.logs['plant_node'])}")
        _stop(procs, ("identifier_node", "controller_node", "live_node"))
        _stop(procs, ("recorder_node",), grace=15.0)
        run.statuses = {n: p.returncode for n, p in procs.items()}
        if run.statuses["recorder_node"] != 0:
            raise GraphError(
                f"recorder_node ended with status {run.statuses['recorder_node']}:\n{_tail(run.logs['recorder_node'])}"
            )
        return run
    finally:
        _stop(procs, ("plant_node", "controller_node", "identifier_node", "live_node"))
        _stop(procs, ("recorder_node",), grace=15.0)
        for h in handles.values():
            h.close()
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt
