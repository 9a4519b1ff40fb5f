"""The floor of an rclpy loop on this machine: what the graph's real-time loop is compared with.

Two plain rclpy nodes in one process on one EventsExecutor: a timer at the ECP
sample period publishes a JointState, the second node answers each with a
WrenchStamped carrying its stamp, and the first measures the latency (publication
to the answer's arrival, monotonic clock) and counts an answer that has not arrived
by the next tick as late, as the plant does. No identifier, no recorder, no
numerics: the middleware, the executor and the machine. Prints one JSON line.

    .venv/bin/python bench/rclpy_floor.py [--seconds 60] [--priority 0]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from avc_ros.net.domains import ensure_session_domain  # noqa: E402

ensure_session_domain()  # a ROS domain of this benchmark's own, unless ROS_DOMAIN_ID is set

H = 0.000884  # s, the ECP sample period


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority of the process (0 = off)")
    args = ap.parse_args()

    import numpy as np
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from avc_ros.nodes import realtime
    from avc_ros.nodes.process import steady_clock

    rclpy.init()
    plant, controller = rclpy.create_node("floor_plant"), rclpy.create_node("floor_controller")
    state_pub = plant.create_publisher(JointState, "floor/state", 10)
    force_pub = controller.create_publisher(WrenchStamped, "floor/force", 10)
    sent: dict[int, float] = {}
    latencies: list[float] = []
    count = {"k": 0, "late": 0, "answered": -1}
    n = int(round(args.seconds / H))
    done = rclpy.task.Future()

    def tick():
        k = count["k"]
        if k and count["answered"] != k - 1:
            count["late"] += 1
        if k >= n:
            done.set_result(True)
            return
        msg = JointState(name=["primary_cart", "absorber_cart"], position=[0.0, 0.0], velocity=[0.0, 0.0])
        msg.effort = [0.0, 0.0]
        msg.header.stamp.nanosec = k
        sent[k] = time.monotonic()
        state_pub.publish(msg)
        count["k"] = k + 1

    def on_state(msg):
        answer = WrenchStamped()
        answer.header.stamp = msg.header.stamp
        force_pub.publish(answer)

    def on_force(msg):
        k = msg.header.stamp.nanosec
        t = sent.pop(k, None)
        if t is not None:
            latencies.append(time.monotonic() - t)
            count["answered"] = k

    controller.create_subscription(JointState, "floor/state", on_state, 10)
    plant.create_subscription(WrenchStamped, "floor/force", on_force, 10)
    executor = EventsExecutor()
    for node in (plant, controller):
        executor.add_node(node)
    status = realtime.apply(args.priority, "", False, lambda s: None, lambda s: None, lambda s: None)
    deadline = time.monotonic() + 10
    while controller.count_publishers("floor/state") < 1 or plant.count_publishers("floor/force") < 1:
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise SystemExit("rclpy_floor: the two nodes did not discover each other")
    executor.spin_once(timeout_sec=0.5)
    cpu0, wall0 = time.process_time(), time.monotonic()
    plant.create_timer(H, tick, clock=steady_clock())
    while not done.done():
        executor.spin_until_future_complete(done, timeout_sec=0.5)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    a = np.asarray(latencies)
    print(
        json.dumps(
            {
                "samples": n,
                "answered": int(a.size),
                "late_commands": count["late"],
                "late_command_fraction": count["late"] / n,
                "latency_p50_ms": 1e3 * float(np.percentile(a, 50)),
                "latency_p99_ms": 1e3 * float(np.percentile(a, 99)),
                "latency_max_ms": 1e3 * float(a.max()),
                "cpu_fraction": cpu / wall,
                "realtime_priority": status.get("realtime_priority"),
            }
        )
    )
    executor.shutdown()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
