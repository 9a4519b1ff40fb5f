"""Running a node as a process: discovery on this machine, the executor, signals, the exit status."""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import os
import signal
import sys
from collections.abc import Callable

from .. import interfaces as ifc
from ..config import ConfigError
from ..core.params import error_line
from .participant import OTHER_MIDDLEWARE, RELEASED, release_discovery_listener

#: s the teardown of a node process may take, from the stop signal (or the end of its run) to its exit: past
#: it every thread's Python stack goes to stderr and the process exits with status 1 instead of hanging.
#: A teardown is the final diagnostics, the subscribers' acknowledgements (:func:`wait_for_acks`, not counted)
#: and the middleware's shutdown: from SIGINT to exit, standalone nodes of the two-namespace
#: lockstep graph took 1.3 s (median) and at most 2.6 s in the 1764 timed of 1770 exits (295 runs) on the
#: shared, loaded 2-core machine; one hung (nodes/participant.py). 10 s is well past that and still inside ``avc run``'s
#: grace for the recorder (15 s, graph.py). The recorder's finishing of the bag is not counted
#: (:func:`teardown_paused`): what is recorded is written whatever it takes.
TEARDOWN_TIMEOUT = 10.0


class TeardownWatchdog:
    """The bound on a node process's teardown: ``arm()`` starts it (once; later calls keep the deadline),
    ``paused()`` suspends it for work whose length is the data's (the recorder finishing its bag) and
    starts a new period after it. faulthandler's own thread does the dump and the exit, so it fires whatever
    the main thread is blocked in, the GIL held or not."""

    def __init__(self, seconds: float = TEARDOWN_TIMEOUT):
        self.seconds = seconds
        self.armed = False

    def arm(self) -> None:
        if not self.armed:
            self.armed = True
            faulthandler.dump_traceback_later(self.seconds, exit=True, file=sys.stderr)

    def disarm(self) -> None:
        if self.armed:
            self.armed = False
            faulthandler.cancel_dump_traceback_later()

    @contextlib.contextmanager
    def paused(self):
        if not self.armed:
            yield
            return
        self.disarm()
        try:
            yield
        finally:
            self.arm()


#: the process's watchdog (one per process: faulthandler has one timer)
watchdog = TeardownWatchdog()


def teardown_paused():
    """Suspend the teardown watchdog while the block runs (a no-op where it is not armed)."""
    return watchdog.paused()


def dump_stacks_on_sigusr1() -> None:
    """SIGUSR1 writes every thread's Python stack to stderr (the process goes on): how to see where a node
    process that does not exit waits (``kill -USR1 PID``; the test helpers send it before they give up)."""
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)


def localhost_default() -> None:
    """DDS discovery stays on this machine unless the user chose otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def exit_process(status: int) -> None:
    """End a node process run as ``python -m avc_ros.nodes.NODE`` with ``status``, once :func:`run_nodes` has shut
    everything down (the bag closed, final counts written, the middleware's participants destroyed): the output
    flushed, then ``os._exit``. The interpreter's own finalization that it skips (module teardown, numba's LLVM,
    the middleware's static objects) took 0.6 s of the loop container's exit and held ``avc run`` back by as
    much (a 1 s lockstep run: the loop container's last log line to its exit)."""
    import logging

    rclpy = sys.modules.get("rclpy")
    if rclpy is not None:  # the participant itself: its end is announced, the others' graphs drop it at once
        with contextlib.suppress(Exception):
            rclpy.get_default_context().destroy()
    with contextlib.suppress(Exception):
        logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status if isinstance(status, int) else 1)


def make_executor(kind: str):
    """The executor the nodes use: ``events`` (rclpy.experimental.EventsExecutor) or ``single``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def spin_until_done(executor, done, until: Callable[[], bool] | None = None) -> None:
    """Spin until the Future ``done`` completes (or ``until()`` is true, checked every 0.5 s).

    Always with a finite timeout: in these rclpy wheels the EventsExecutor's
    spin_until_future_complete without one busy-waits and never dispatches.
    """
    while not done.done() and not (until is not None and until()):
        executor.spin_until_future_complete(done, timeout_sec=0.5)


def run_node(factory: Callable[[], object], argv: list[str] | None = None) -> int:
    """Create the node from ``factory``, spin it until it is done or signalled; returns the exit status.

    The node provides ``executor_kind``, ``done`` (an rclpy Future whose result
    is ``(status, reason)``), ``run(executor)`` and ``close()``, and a wall-clock
    timer of its own (Python signal handlers run between callbacks). SIGINT and
    SIGTERM complete ``done``, so ``close()`` still runs with the context alive
    (final diagnostics, zero force). An invalid parameter ends with one line
    naming it and status 2. SIGUSR1 dumps every thread's stack to stderr; a
    teardown longer than :data:`TEARDOWN_TIMEOUT` dumps them and exits with
    status 1 (:class:`TeardownWatchdog`).
    """

    def build():
        node = factory()
        return [node], node.executor_kind, node.run

    return run_nodes(build, argv)


def run_nodes(build: Callable[[], tuple], argv: list[str] | None = None) -> int:
    """Several nodes in one process on one executor (:func:`run_node` is the case of one).

    ``build()`` creates the nodes and returns ``(nodes, executor_kind, run)``,
    ``run(executor)`` spinning until the process should end and returning
    ``(status, reason)``; the first node is the primary (its ``done`` and log
    carry the process's outcome). Every node provides ``done`` and ``close()``;
    they are closed in order, the primary first. A ConfigError from ``build``
    ends with one line naming the parameter and status 2. The teardown watchdog
    is armed when the first stop signal arrives or ``run`` returns, and stays
    armed to the process's exit.
    """
    localhost_default()
    dump_stacks_on_sigusr1()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    argv = sys.argv if argv is None else argv
    prog = os.path.basename(argv[0]) if argv else "avc_ros"
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    holder: dict = {"nodes": []}

    def on_signal(signum, _frame):
        watchdog.arm()
        nodes = holder["nodes"]
        if not nodes:
            raise KeyboardInterrupt
        for node in nodes:
            if not node.done.done():
                node.done.set_result((ifc.EXIT_OK, f"stopped by {signal.Signals(signum).name}"))

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = ifc.EXIT_OK
    try:
        try:
            nodes, executor_kind, run = build()
        except ConfigError as e:
            print(f"{prog}: error: {error_line(e)}", file=sys.stderr)
            return ifc.EXIT_USAGE
        holder["nodes"] = nodes
        # on this machine, avc run finds these nodes at once (discovery takes up to seconds): net/domains.py
        from ..net.domains import announce_nodes

        announce_nodes(
            rclpy.get_default_context().get_domain_id(),
            [n.get_fully_qualified_name() for n in nodes],
            os.environ.get(ifc.RUN_ID_ENV, ""),
        )
        # Everything built so far (modules, nodes, the middleware's objects) lives until the process ends: out
        # of the collector's reach, a full collection during the run takes 0.2 ms instead of 18 ms (measured
        # in loop_container: 18 ms is 20 samples without a command)
        gc.collect()
        gc.freeze()
        # Python runs signal handlers between callbacks; this timer guarantees there is one every 0.1 s.
        nodes[0].create_timer(0.1, lambda: None, clock=steady_clock())
        try:
            executor = make_executor(executor_kind)
            for node in nodes:
                executor.add_node(node)
            status, reason = run(executor)
            if reason:
                (nodes[0].get_logger().error if status else nodes[0].get_logger().info)(reason)
        finally:
            watchdog.arm()
            for node in nodes:
                if not node.done.done():
                    node.done.set_result((ifc.EXIT_OK, "stopped with its process"))
            for node in nodes:
                node.close()
            # before the middleware destroys the participant: its own wait for discovery callbacks spins in
            # these wheels and can starve the callback it waits for (nodes/participant.py)
            outcome = release_discovery_listener(nodes[0])
            if outcome != RELEASED:
                log = nodes[0].get_logger()
                (log.debug if outcome.startswith(OTHER_MIDDLEWARE) else log.warning)(
                    f"the participant's discovery listener was not detached: {outcome}"
                )
            for node in nodes:
                node.destroy_node()
    except KeyboardInterrupt:
        status = ifc.EXIT_INTERRUPTED
    finally:
        watchdog.arm()
        from ..net.domains import withdraw_nodes

        withdraw_nodes()  # the nodes are gone: avc run need not find them
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


def ack_timeout():
    from rclpy.duration import Duration

    return Duration(seconds=1.0)


def wait_for_acks(publishers) -> None:
    """Wait up to :func:`ack_timeout` per publisher until its subscribers have acknowledged everything. Not
    counted by the teardown watchdog: each wait is bounded by its timeout, and a subscriber that has stopped
    (a frozen recorder) makes them add up to a second per publisher, ten in a container that hosts every node."""
    with teardown_paused():
        for pub in publishers:
            pub.wait_for_all_acked(ack_timeout())


def steady_clock():
    """The monotonic clock, for watchdogs and diagnostics: it runs whatever /clock does."""
    from rclpy.clock import Clock
    from rclpy.clock_type import ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
