"""Running a node as a process: discovery on this machine, the executor, signals, the exit status."""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable

from .. import interfaces as ifc
from ..config import ConfigError


def localhost_default() -> None:
    """DDS discovery stays on this machine unless the user chose otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def make_executor(kind: str):
    """The executor the nodes use: ``events`` (rclpy.experimental.EventsExecutor) or ``single``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def spin_until_done(executor, done) -> None:
    """Spin until the Future ``done`` completes.

    Always with a finite timeout: in these rclpy wheels the EventsExecutor's
    spin_until_future_complete without one busy-waits and never dispatches.
    """
    while not done.done():
        executor.spin_until_future_complete(done, timeout_sec=0.5)


def run_node(factory: Callable[[], object], argv: list[str] | None = None) -> int:
    """Create the node from ``factory``, spin it until it is done or signalled; returns the exit status.

    The node provides ``executor_kind``, ``done`` (an rclpy Future whose result
    is ``(status, reason)``), ``run(executor)`` and ``close()``, and a wall-clock
    timer of its own (Python signal handlers run between callbacks). SIGINT and
    SIGTERM complete ``done``, so ``close()`` still runs with the context alive
    (final diagnostics, zero force). An invalid parameter ends with one line
    naming it and status 2.
    """
    localhost_default()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    argv = sys.argv if argv is None else argv
    prog = os.path.basename(argv[0]) if argv else "avc_ros"
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    holder = {}

    def on_signal(signum, _frame):
        node = holder.get("node")
        if node is not None and not node.done.done():
            node.done.set_result((ifc.EXIT_OK, f"stopped by {signal.Signals(signum).name}"))
        elif node is None:
            raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = ifc.EXIT_OK
    try:
        try:
            node = factory()
        except ConfigError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return ifc.EXIT_USAGE
        holder["node"] = node
        # Python runs signal handlers between callbacks; this timer guarantees there is one every 0.1 s.
        node.create_timer(0.1, lambda: None, clock=steady_clock())
        try:
            executor = make_executor(node.executor_kind)
            executor.add_node(node)
            status, reason = node.run(executor)
            if reason:
                (node.get_logger().error if status else node.get_logger().info)(reason)
        finally:
            node.close()
            node.destroy_node()
    except KeyboardInterrupt:
        status = ifc.EXIT_INTERRUPTED
    finally:
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


def ack_timeout():
    from rclpy.duration import Duration

    return Duration(seconds=1.0)


def steady_clock():
    """The monotonic clock, for watchdogs and diagnostics: it runs whatever /clock does."""
    from rclpy.clock import Clock
    from rclpy.clock_type import ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
