"""``avc sim`` runs the selected driver behind the plant node's safety limits (issue 25 item 3).

The offline loop's plant is :class:`avc_ros.drivers.offline.HostedDriver`: the driver ``plant_node.driver``
names, behind :class:`~avc_ros.drivers.host.HostLoop`, as in a lockstep ``avc run``. Each test checks a
consequence against a second computation: the core plant model stepped by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from avc_ros.config import load_config
from avc_ros.core import scenario as sc
from avc_ros.core.simulation import DirectPlant, simulate_closed_loop
from avc_ros.drivers import base
from avc_ros.drivers.sim import SimDriver
from avc_ros.offline.scenarios import closed_loop, run_sim

OFFSET = 1e-3  # m


class OffsetDriver(SimDriver):
    """The plain simulated plant, its x1 measured OFFSET too high (a sensor zeroed off the rest position)."""

    name = "offset_test"

    def measure(self):
        s = super().measure()
        return base.Sample(s.t, s.state._replace(x1=s.state.x1 + OFFSET), s.applied)


class _EntryPoint:
    def __init__(self, cls):
        self.cls = cls

    def load(self):
        return self.cls


@pytest.fixture
def offset_driver(monkeypatch):
    """OffsetDriver registered as the driver ``offset_test``, as an installed package's entry point would be."""
    known = base.registry.available()
    monkeypatch.setattr(base.registry, "available", lambda: {**known, "offset_test": _EntryPoint(OffsetDriver)})


def test_the_selected_driver_is_what_avc_sim_runs(offset_driver):
    """With the offset driver, every measured x1 of the closed loop and of the uncontrolled companion is its
    true x1 plus the offset (to rounding), the controller sees it (a different loop from the plain sim's), and
    the metrics name the driver."""
    metrics, r, free = run_sim(load_config(None, ["plant_node.driver=offset_test"]), 2.0)
    _, plain, _ = run_sim(load_config(None, []), 2.0)
    assert metrics["driver"] == "offset_test"
    for res in (r, free):
        np.testing.assert_allclose(res.series["x1"] - res.series["x1_true"], OFFSET, rtol=0, atol=1e-15)
    assert np.max(np.abs(r.series["u"] - plain.series["u"])) > 1.0  # N: the offset is fed back
    np.testing.assert_array_equal(plain.series["x1"], plain.series["x1_true"])


def test_the_plant_nodes_force_limit_acts_offline():
    """A plant force limit below the controller's clips the commands as the plant node does: the run equals the
    core plant stepped by hand under the commands clipped to +-1.5 N, bit for bit, and counts each clipped one."""
    cfg = load_config(None, ["plant_node.force_limit=1.5"])
    metrics, r, _ = run_sim(cfg, 1.5)
    u = r.series["u"]
    assert np.max(np.abs(u)) > 1.5
    assert metrics["clipped_commands"] == int(np.sum(np.abs(u[:-1]) > 1.5))  # the last sample's is never written
    plant = cfg.section("plant_node")
    port = DirectPlant(sc.build_plant(plant), sc.build_sensor(plant), plant["sample_period"])
    x1 = []
    for command in np.clip(u, -1.5, 1.5):
        x1.append(port.read()[3])
        port.write(float(command))
    np.testing.assert_array_equal(np.array(x1), r.series["x1_true"])


def test_a_travel_fault_latches_zero_force_offline_and_is_reported(tmp_path, capsys):
    """F0 = 40 N drives the absorber past x2_limit (0.1 m): from the sample after the fault the plant runs at
    zero force (the core plant stepped by hand from that state with u = 0 gives the same x1 to rounding), the
    metrics list the fault, and ``avc sim`` exits 3 with the fault on stderr, as ``avc run`` does."""
    from avc_ros.app.cli import main

    sets = ["plant_node.disturbance_amplitude=40.0"]
    metrics, r, _ = run_sim(load_config(None, sets), 4.0)
    (fault,) = metrics["faults"]
    assert fault["fault"] == "travel_limit" and "x2 = " in fault["detail"]
    x2 = r.series["x2"]
    k = int(np.argmax(np.abs(x2) > 0.1))  # the sample where the fault latched
    assert 0 < k < len(x2) - 100
    cfg = load_config(None, sets)
    plant = cfg.section("plant_node")
    model = sc.build_plant(plant)
    h = plant["sample_period"]
    # the plant's state at sample k, rebuilt by the driver's own loop: the hosted run up to k
    port = DirectPlant(model, sc.build_sensor(plant), h)
    for command in r.series["u"][:k]:
        port.read()
        port.write(float(np.clip(command, -50.0, 50.0)))
    tail = []
    for _ in range(len(x2) - k):
        tail.append(port.read()[3])
        port.write(0.0)
    np.testing.assert_allclose(np.array(tail), r.series["x1_true"][k:], rtol=0, atol=1e-12)

    code = main(["sim", "--duration", "4", "--quiet", "--no-figures", "--out", str(tmp_path), "--set", *sets])
    assert code == 3
    assert "avc sim: fault: travel_limit x 1" in capsys.readouterr().err


def test_the_hosted_loop_is_the_direct_loop_on_the_sim_driver():
    """On the sim driver, within the limits, the hosted loop computes what the core loop on the plant model
    computes, every column bit for bit (robust path, encoders, the one-sample delay)."""
    sets = ["controller_node.scheme=robust", "identifier_node.method=algebraic_ekf", "/**.actuation_delay=1"]
    sets += ["plant_node.encoder_counts_per_meter=226600", "plant_node.velocity_from_positions=true"]
    cfg = load_config(None, sets)
    hosted, _ = closed_loop(cfg, 1.5)
    plant, ident, ctrl = (cfg.section(s) for s in ("plant_node", "identifier_node", "controller_node"))
    h = plant["sample_period"]
    from avc_ros.core.control import build_law

    direct = simulate_closed_loop(
        sc.build_plant(plant), sc.build_sensor(plant), sc.build_estimator(ident, h), build_law(ctrl, h),
        sc.build_trajectory(ctrl), h, 1.5, actuation_delay=1,
    )  # fmt: skip
    assert hosted.meta["plant"]["clipped_commands"] == 0 and hosted.meta["plant"]["slewed_commands"] == 0
    for name, values in direct.series.items():
        np.testing.assert_array_equal(hosted.series[name], values, err_msg=name)


def test_the_sample_clock_counts_due_samples_ends_the_run_and_gives_up_waiting():
    """SampleClock, the plant node's timing without ROS: at h = 1 ms a tick base put at sample 5 makes sample
    5 + n due n ms later (a late tick sees every sample it missed: 3.5 ms later, samples up to 8); a 10 ms run is
    finished at sample 10 and not before, a run of duration 0 never; in lockstep a sample is sent again 0.2 s
    after it was last sent, and after ``timeout`` s without its command the wait is over, however often it was
    sent again."""
    from avc_ros.drivers.host import SampleClock

    c = SampleClock(0.001, 0.010)
    c.start_ticks(5, 100.0)
    # (half a sample off the boundaries: a tick exactly on one may fall either side of it in floating point)
    assert [c.due(100.0 + d) for d in (0.0005, 0.0014, 0.0016, 0.0035)] == [5, 6, 6, 8]
    assert not c.finished(9) and c.finished(10) and not SampleClock(0.001).finished(10**9)
    c.published(200.0)
    assert c.lockstep_watch(200.1, 5.0) == "" and c.lockstep_watch(200.21, 5.0) == "retry"
    c.republished(200.21)
    assert c.lockstep_watch(200.3, 5.0) == ""
    for now in (200.42, 200.63, 204.9):
        assert c.lockstep_watch(now, 5.0) == "retry"
        c.republished(now)
    assert c.lockstep_watch(205.01, 5.0) == "timeout"
    c.published(205.02)  # the command came: the next sample
    assert c.lockstep_watch(205.03, 5.0) == ""
