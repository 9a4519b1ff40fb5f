"""``avc run``: the node graph as processes, started, watched and stopped.

Two layouts (``layout``). ``processes``: the recorder, the identifier, the
controller and the plant each run as ``python -m avc_ros.nodes.<node>``.
``composed`` (the default in real time): the plant and the controller run in
one process, ``loop_container`` (:mod:`avc_ros.nodes.container`), on one
executor, with the identifier and the recorder in processes of their own, off
the critical path. Every process takes one effective parameter file (written
to the output directory), the same file ``ros2 run ... --params-file`` takes.
The plant is a managed node: ``avc run`` takes it through configure and
activate (as ``ros2 lifecycle set`` would); it starts the loop once the others
subscribe, and ends it after its ``duration``; then the others are stopped with SIGINT (the recorder last:
it finalises the bag) and the recording is analysed. A node that exits early, a run that
does not finish in time, or Ctrl-C stops every process and ends non-zero.

Process faults: the children run in a process group of their own (a terminal's
Ctrl-C reaches ``avc run`` only, which stops them in order; a second Ctrl-C
hurries the nodes but still lets the recorder finish the bag), and each is
started with PR_SET_PDEATHSIG = SIGTERM, so that if ``avc run`` itself is
killed they stop too (the recorder finalising the bag). Two runs never share a
ROS domain: a run claims its domain with a lock (per network namespace) and
checks that none of its node names exists there; with ROS_DOMAIN_ID set it
refuses to start when either is taken, without it it takes the first free
domain from 0.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..config import NODE_SECTIONS, Config, params_file_text
from ..interfaces import EXIT_USAGE, RUN_ID_ENV
from ..net.domains import MAX_DOMAIN_ID, DomainLock, nodes_on_domain, session_held
from ..net.transport import OFF_LOOP, loop_environment, off_loop_environment, resolve_transport
from ..nodes.stats import SENT_COUNTS_ENV, read_sent_counts
from .graph_plan import LAYOUTS, LOOP, graph_nodes

#: every node name a run needs on its domain (``avc run``'s own lifecycle client included)
RUN_NAMES = ("/plant_node", "/controller_node", "/identifier_node", "/recorder_node", f"/{LOOP}", "/avc_run_lifecycle")

PR_SET_PDEATHSIG = 1


class GraphError(Exception):
    """The graph did not complete: a node died, a watchdog fired or the run timed out."""


class GraphBusy(GraphError):
    """The run cannot start: its ROS domain, or a node name it needs there, is taken (another run)."""


class GraphInterrupted(GraphBusy):
    """The run was ended early because another graph's nodes appeared on its domain (exit 2, as GraphBusy)."""


class GraphUsage(GraphError):
    """The run cannot start by a user's mistake: a node refused its parameters or its port (it exited with
    status 2, EXIT_USAGE), or a ``--place`` namespace does not exist. One line naming the node."""


#: where ``ip netns`` keeps the named network namespaces
NETNS_DIRS = (Path("/run/netns"), Path("/var/run/netns"))


def _node_failed(node: str, status: int, log: Path, when: str) -> GraphError:
    """The error for ``node`` that exited with ``status`` ``when``: GraphUsage (one line: the node's own error
    line from its log) for EXIT_USAGE, else GraphError with the end of its log."""
    if status == EXIT_USAGE:
        lines = [line.strip() for line in _tail(log, 20).splitlines() if line.strip()]
        said = next((line for line in reversed(lines) if "error" in line.lower()), lines[-1] if lines else "")
        return GraphUsage(f"{node} exited with status {status} {when}: {said}")
    return GraphError(f"{node} exited with status {status} {when}:\n{_tail(log)}")


def default_layout(timing_mode: str) -> str:
    """composed in real time (the loop crosses no process boundary); the same in lockstep."""
    return "composed"


def _die_with_parent(parent: int):
    """preexec_fn of the children: SIGTERM when ``avc run`` dies (even by SIGKILL); a process group of their own."""

    def setup():
        os.setpgid(0, 0)
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the prctl
            os._exit(1)

    return setup


def claim_domain(env: dict, names=RUN_NAMES, wait: float = 2.0, listener=None, skip=()) -> DomainLock:
    """The ROS domain of a run, locked. ``ROS_DOMAIN_ID`` in ``env``: that domain, or GraphBusy if another run
    holds it or one of ``names`` is there. Without it: the first domain from 0 that is free of both (and not
    in ``skip``).

    Nodes of ``names`` run by avc_ros processes on this machine are known at once (their announcements,
    :func:`avc_ros.net.domains.nodes_on_domain`); others only by discovery. ``listener(domain_id)``: the
    participant to listen with (a :class:`~avc_ros.nodes.lifecycle_client.LifecycleClient`, whose ``present``
    does the check); the one of the domain taken is handed to the caller as the lock's ``listener`` (open), the
    others are closed. Without it a probe participant listens and is closed.

    ``wait``: how long a fresh participant listens for the domain's nodes before the claim: 0 when the run
    watches for them while it goes on (its nodes carry an enclave of their own). Discovery of a running node
    by a fresh participant takes 0.02-2.1 s (:attr:`LifecycleClient.LISTEN`); 1 s missed a running plant_node
    on a loaded machine, and the run then hung on the other plant's lifecycle."""
    from ..nodes.lifecycle_client import nodes_present

    given = env.get("ROS_DOMAIN_ID", "").strip()
    if given:
        try:
            domain = int(given)
        except ValueError:
            raise GraphBusy(f"ROS_DOMAIN_ID = {given!r}: not an integer") from None
        candidates = [domain]
    else:
        candidates = [d for d in range(MAX_DOMAIN_ID + 1) if d not in skip]
    for domain in candidates:
        if not given and session_held(domain):  # a test or benchmark session's domain: its graphs are there
            continue
        lock = DomainLock(domain)
        if not lock.acquire():
            if given:
                raise GraphBusy(
                    f"ROS domain {domain} is in use by another avc run or replay (pid {lock.holder()}); "
                    "set another ROS_DOMAIN_ID, or unset it to take a free one"
                )
            continue
        local = {pid: [n for n in nodes if n in names] for pid, nodes in nodes_on_domain(domain).items()}
        local = {pid: nodes for pid, nodes in local.items() if nodes}
        if local:
            lock.release()
            if given:
                who = "; ".join(f"{', '.join(nodes)} (pid {pid})" for pid, nodes in sorted(local.items()))
                raise GraphBusy(
                    f"ROS domain {domain} already has {who}, outside any avc run (another graph?); "
                    "set another ROS_DOMAIN_ID, or unset it to take a free one"
                )
            continue
        if listener is None and wait <= 0:  # nothing to listen for: the run watches while it goes on
            return lock
        probe = listener(domain) if listener is not None else None
        try:
            taken = probe.present(names, wait) if probe is not None else nodes_present(names, domain, wait)
        except BaseException:
            if probe is not None:
                probe.close()
            lock.release()
            raise
        if not taken:
            lock.listener = probe
            return lock
        if probe is not None:
            probe.close()
        lock.release()
        if given:
            raise GraphBusy(foreign_message(domain, taken))
    raise GraphBusy(f"no free ROS domain in 0..{MAX_DOMAIN_ID}")


def foreign_message(domain: int, taken) -> str:
    return (
        f"ROS domain {domain} already has {', '.join(taken)} (another graph?); "
        "set another ROS_DOMAIN_ID, or unset it to take a free one"
    )


class ForeignGraph(Exception):
    """Nodes of the run's names with another enclave were discovered on the run's domain while it started or
    ran: another graph's (:func:`run_graph` ends the run, then moves to another domain or refuses)."""

    def __init__(self, domain: int, taken, late: bool = False):
        super().__init__(foreign_message(domain, taken))
        self.domain = domain
        self.late = late  # found after the run's start-up: the run is not started again, its bag is kept


@dataclass
class GraphRun:
    out: Path
    bag: Path
    wall_time: float = 0.0
    statuses: dict = field(default_factory=dict)
    cpu_seconds: dict = field(default_factory=dict)  # user + system CPU of the processes but the plant's (Linux)
    logs: dict = field(default_factory=dict)
    layout: str = "processes"
    domain_id: int | None = None
    interrupts: int = 0  # Ctrl-C (SIGINT/SIGTERM) received while stopping
    sent: dict = field(default_factory=dict)  # topic -> messages the nodes sent, from their own final counts


def node_command(node: str, params_file: Path, extra: list[str] = ()) -> list[str]:
    module = "container" if node == LOOP else node
    return [sys.executable, "-m", f"avc_ros.nodes.{module}", "--ros-args", "--params-file", str(params_file), *extra]


def run_specs(params: Path, bag_path: Path, lockstep: bool, layout: str = "processes", live_port: int | None = None):
    """The processes ``avc run`` starts (the launch file's, with the plant's lifecycle managed by avc run)."""
    return graph_nodes(str(params), str(bag_path), lockstep, managed=True, layout=layout, live_port=live_port)


def _placement_prefixes(specs, place: dict[str, str]) -> dict[str, list[str]]:
    """process -> the ``ip netns exec NS`` prefix of its network namespace (``place``: node -> namespace); the
    nodes one process hosts must be placed together."""
    known = {spec.name for spec in specs} | {h.name for spec in specs for h in spec.hosted}
    unknown = sorted(set(place) - known)
    if unknown:
        raise GraphError(
            f"--place {', '.join(unknown)}: not a node of this run (its nodes: {', '.join(sorted(known))})"
        )
    for node, ns in sorted(place.items()):
        if not any((d / ns).exists() for d in NETNS_DIRS):
            raise GraphUsage(f"--place {node}={ns}: no network namespace {ns!r} (ip netns list; ip netns add {ns})")
    prefixes = {}
    for spec in specs:
        names = {place[n] for n in [spec.name, *(h.name for h in spec.hosted)] if n in place}
        if len(names) > 1:
            hosted = ", ".join(h.name for h in spec.hosted)
            raise GraphError(
                f"--place: {hosted} share the process {spec.name}; place them together or use --layout processes"
            )
        prefixes[spec.name] = ["ip", "netns", "exec", names.pop()] if names else []
    return prefixes


def node_commands(specs, out: Path) -> dict[str, list[str]]:
    """The command line of each process of ``specs`` (:func:`avc_ros.app.graph_plan.graph_nodes`): its parameter
    files, then the overrides of its node(s) in a file of their own under ``/**/NODE`` (written to ``out``),
    which the later file makes win over the shared file's node sections."""
    commands = {}
    for spec in specs:
        files = list(spec.params_files)
        if spec.node_overrides():
            f = out / f"{spec.name}.overrides.yaml"
            f.write_text(spec.overrides_yaml())
            files.append(str(f))
        extra = [a for path in files[1:] for a in ("--params-file", path)]
        commands[spec.name] = node_command(spec.name, Path(files[0]), extra)
    return commands


def graph_environment() -> dict:
    """The children's environment: discovery on this machine unless the user chose otherwise."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _stop(procs: dict[str, subprocess.Popen], names, grace: float = 5.0, hurry=None) -> None:
    """SIGINT ``names`` (those still running), wait up to ``grace`` s, then SIGKILL; ``hurry()`` true (a
    second Ctrl-C) cuts the wait to 0.5 s. A node that is still running when its time is up is sent SIGUSR1
    first and given 0.5 s: it writes every thread's stack to its log (nodes/process.py), the evidence of
    where it waited."""
    live = [n for n in names if procs.get(n) is not None and procs[n].poll() is None]
    for n in live:
        procs[n].send_signal(signal.SIGINT)
    start = time.monotonic()
    for n in live:
        while procs[n].poll() is None:
            limit = 0.5 if hurry is not None and hurry() else grace
            if time.monotonic() - start > limit:
                _kill_with_stacks(procs[n])
                break
            time.sleep(0.02)


def _kill_with_stacks(proc: subprocess.Popen, dump_wait: float = 0.5) -> None:
    """SIGUSR1 (a node dumps its threads' stacks), ``dump_wait`` s, then SIGKILL."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGUSR1)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(dump_wait)
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time (s) of a live process, from /proc (None where unavailable)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_enclave() -> str | None:
    """An enclave name unique to this run (``/avc_run_PID``), or None with SROS 2 on (``ROS_SECURITY_ENABLE``:
    there an enclave names the run's keys, and the user's choice stands). Without security an enclave is a
    label in the participant's user data, which the graph API reports with each node."""
    if os.environ.get("ROS_SECURITY_ENABLE", "").lower() == "true":
        return None
    return f"/avc_run_{os.getpid()}"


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
    layout: str | None = None,
    announce=None,
    live_port: int | None = None,
    place: dict[str, str] | None = None,
    off_loop_transport: str = "auto",
) -> GraphRun:
    """Run the configured scenario through the node graph; raises GraphError when it does not complete
    (GraphBusy when it cannot start on its domain). ``announce(text)`` is told the domain when one was chosen.

    ``live_port``: also run ``live_node``, serving the graph to Foxglove on that port (see avc_ros.net.live).
    ``place``: node -> network namespace to start it in (``ip netns exec NS``; the others start where
    ``avc run`` runs, which also takes the plant through its lifecycle, so it must reach the plant).
    ``off_loop_transport``: how the recorder and the live node receive (:mod:`avc_ros.net.transport`).

    The run does not wait for discovery before it starts: it watches for another graph's nodes of its names
    (another enclave) while it starts and runs. One found ends the run (zero force, every process stopped). In
    the first :attr:`LifecycleClient.LISTEN` s from its claim, on a domain the run chose itself, it starts again
    on the next free one (its partial bag removed); on the user's ``ROS_DOMAIN_ID``, or later, it is refused
    (GraphBusy), the bag kept."""
    skip: set[int] = set()
    fresh = not bag_path.exists()
    while True:
        try:
            return _run_graph_once(
                cfg, out, bag_path, timeout, progress, layout, announce, live_port, place, off_loop_transport, skip
            )
        except ForeignGraph as e:
            if e.late:
                raise GraphInterrupted(str(e)) from None
            if os.environ.get("ROS_DOMAIN_ID", "").strip():
                raise GraphBusy(str(e)) from None
            skip.add(e.domain)
            if announce is not None:
                announce(f"{e}: the run starts again on another domain")
            if fresh:
                shutil.rmtree(bag_path, ignore_errors=True)


def _run_graph_once(
    cfg, out, bag_path, timeout, progress, layout, announce, live_port, place, off_loop_transport, skip
) -> GraphRun:
    """One try of :func:`run_graph` on a domain not in ``skip``; ForeignGraph when another graph is found."""
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    cfg = copy.deepcopy(cfg)
    timing_mode = cfg.section("plant_node")["timing_mode"]
    lockstep = timing_mode == "lockstep"
    layout = layout or default_layout(timing_mode)
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    # the graph's processes and their nodes' overrides: one definition with the launch file (graph_plan)
    params = out / "params.yaml"
    specs = run_specs(params, bag_path, lockstep, layout, live_port)
    prefixes = _placement_prefixes(specs, place or {})
    for spec in specs:  # the effective file (stored in the bag) shows the overrides too
        for node, values in spec.node_overrides().items():
            for key, value in values.items():
                if node in cfg.values and key in cfg.schema(node) and node not in ("recorder_node", "live_node"):
                    cfg.set(node, key, value, "avc run")
    # every node's section, the recorder's and the live node's too: their --set values reach them
    sections = (
        NODE_SECTIONS
        + ((LOOP,) if layout == "composed" else ())
        + tuple(s.name for s in specs if s.name in ("recorder_node", "live_node"))
    )
    params.write_text(params_file_text(cfg, sections))
    commands = node_commands(specs, out)
    enclave = run_enclave()
    if enclave is not None:  # the run's own nodes are told from others of the same name by it
        commands = {node: [*cmd, "--enclave", enclave] for node, cmd in commands.items()}
    run = GraphRun(out, bag_path, layout=layout)
    order = [spec.name for spec in specs]
    loop = order[-1]  # the plant's process: plant_node, or the container that hosts it
    env = graph_environment()
    # each node's final sent counts, written at its exit: what the bag must hold (nodes/stats.py)
    sent_dir = logs / "sent"
    sent_dir.mkdir(exist_ok=True)
    for f in sent_dir.glob("*.json"):
        f.unlink()
    env[SENT_COUNTS_ENV] = str(sent_dir.resolve())
    from ..nodes.lifecycle_client import DuplicateNode, LifecycleClient, LifecycleError

    # With an enclave the run's lifecycle client tells the run's nodes from others at any time: the run starts at
    # once and the client watches for foreign ones to its end. Without one (SROS 2) the client listens from the
    # claim on, and the claim's 2 s count towards the LISTEN it needs before it may count the plants
    if enclave is not None:  # the client is created once the processes are starting (off their critical path)
        lock, lifecycle = claim_domain(env, wait=0.0, skip=skip), None
    else:
        lock = claim_domain(env, listener=LifecycleClient, skip=skip)
        lifecycle = lock.listener
    run.domain_id = lock.domain_id
    env["ROS_DOMAIN_ID"] = str(lock.domain_id)
    env[RUN_ID_ENV] = f"avc_run_{os.getpid()}_{time.time_ns()}"  # in every node's diagnostics, and in the bag
    if announce is not None and not os.environ.get("ROS_DOMAIN_ID", "").strip():
        announce(f"ROS domain {lock.domain_id} (ROS_DOMAIN_ID={lock.domain_id} to watch the run)")
    # with udp, the recorder and the live node over UDP on loopback: a frozen one cannot hold the loop back
    extra_env = {
        n: off_loop_environment(env, out, resolve_transport(off_loop_transport, lockstep))
        for n in order
        if n in OFF_LOOP and not prefixes[n]
    }
    extra_env[loop] = loop_environment(env, lockstep)
    procs: dict[str, subprocess.Popen] = {}
    handles = {}
    state = {"stopping": False}

    def on_interrupt(signum, frame):
        if state["stopping"]:
            run.interrupts += 1  # stopping already: hurry, but the recorder still finishes the bag
            return
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    start = time.monotonic()
    try:
        # listening before the processes start: by the time the run's plant is up, a foreign one is known
        for node in order:
            run.logs[node] = logs / f"{node}.log"
            handles[node] = open(run.logs[node], "w")  # closed below
            procs[node] = subprocess.Popen(
                prefixes[node] + commands[node],
                stdout=handles[node],
                stderr=subprocess.STDOUT,
                env={**env, **extra_env.get(node, {})},
                preexec_fn=_die_with_parent(os.getpid()),
            )
        plant = procs[loop]
        if lifecycle is None:
            lifecycle = LifecycleClient(lock.domain_id, enclave)
        alive = lambda: all(p.poll() is None for p in procs.values())  # noqa: E731
        try:  # the plant is a managed node: configure (opens the driver), activate (the run may start)
            lifecycle.bring_up("plant_node", alive, timeout, enclave, token=env[RUN_ID_ENV])
        except DuplicateNode:
            raise ForeignGraph(lock.domain_id, ["/plant_node"]) from None
        except LifecycleError as e:
            dead = [n for n in order if procs[n].poll() is not None]  # the first to start is named first
            if not dead:
                raise GraphError(str(e)) from None
            raise _node_failed(dead[0], procs[dead[0]].returncode, run.logs[dead[0]], "while the run started") from None
        if enclave is None:
            lifecycle.close()
            lifecycle = None
        while True:
            # another graph's nodes, discovered only now: the run ends (its processes are stopped in finally).
            # Discovery of a running participant took up to 6 s (nodes/lifecycle_client.py): watched to the end
            if lifecycle is not None:
                taken = lifecycle.foreign(RUN_NAMES)
                if taken:
                    raise ForeignGraph(lock.domain_id, taken, time.monotonic() - lifecycle.created > lifecycle.LISTEN)
            status = plant.poll()
            if status is not None:
                break
            for node, proc in procs.items():
                if node != loop and proc.poll() is not None:
                    raise _node_failed(node, proc.returncode, run.logs[node], "before the run finished")
            if time.monotonic() - start > timeout:
                raise GraphError(f"the run did not finish within {timeout:.0f} s of wall time")
            if progress is not None:
                progress(time.monotonic() - start)
            time.sleep(0.05)
        run.wall_time = time.monotonic() - start
        # the plant has exited (it reports its own CPU time in its final diagnostics); the others are sampled now
        run.cpu_seconds = {n: cpu_seconds(p.pid) for n, p in procs.items() if n != loop}
        if status == EXIT_USAGE:
            raise _node_failed(loop, status, run.logs[loop], "before the run finished")
        if status != 0:
            raise GraphError(f"{loop} ended with status {status}:\n{_tail(run.logs[loop])}")
        state["stopping"] = True
        _stop(procs, [n for n in order if n != "recorder_node"], hurry=lambda: run.interrupts > 0)
        if lifecycle is not None:  # its node is a publisher too (/parameter_events): the recorder's drain waits
            lifecycle.close()  # for the last publisher to leave
            lifecycle = None
        _stop(procs, ("recorder_node",), grace=15.0)
        run.statuses = {n: p.returncode for n, p in procs.items()}
        run.sent = read_sent_counts(sent_dir)
        if run.statuses["recorder_node"] != 0:
            raise GraphError(
                f"recorder_node ended with status {run.statuses['recorder_node']}:\n{_tail(run.logs['recorder_node'])}"
            )
        return run
    finally:
        # from here on an interrupt only hurries the nodes; the recorder is stopped last and finishes the bag
        state["stopping"] = True
        if lifecycle is not None:  # (its close takes 0.1-0.3 s: a second Ctrl-C then ended the teardown itself)
            lifecycle.close()
        _stop(procs, [n for n in reversed(order) if n != "recorder_node"], hurry=lambda: run.interrupts > 0)
        _stop(procs, ("recorder_node",), grace=15.0)
        for h in handles.values():
            h.close()
        lock.release()
        for s, h in previous.items():
            signal.signal(s, h)
