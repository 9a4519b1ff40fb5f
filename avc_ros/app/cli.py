"""The ``avc`` command line: offline reproduction of the chapter's results.

    avc sim            section 6 offline: identification, then certainty-equivalence tracking (Fig. 4)
    avc run            section 6 through the ROS 2 node graph (separate processes), recorded to MCAP
    avc analyze BAG    metrics and figures of a recording, without ROS running
    avc replay BAG     publish a recording with its recorded timing (into a graph under test)
    avc bag info|recover BAG   what a recording holds; a finished copy of a damaged one
    avc ecp-target     the reference real-time target (the simulated plant behind UDP)
    avc conformance    check a plant driver, an estimator or a control law against its interface and rules
    avc identify-msd   section 2: algebraic identification of m, c, k (Fig. 1)
    avc identify-plant the 2-DOF model of the plant at hand (eq. 8), from an excitation run or a bag
    avc sweep FILE     a scenario library's cases in parallel: worst / median per set, JSON

User mistakes (bad parameter files, bad --set values, unwritable output) end
with one line naming what is wrong and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

import numpy as np

from ..analysis.output import write_metrics
from ..bag import BagError, writing
from ..config import ConfigError, load_config
from ..core.params import error_line
from ..interfaces import EXIT_FAILURE, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_USAGE
from ..net.transport import AUTO, TRANSPORTS
from ..offline.scenarios import SimulationDiverged, check_duration, run_identify_msd, run_sim

#: the niceness ``avc run``'s figure process adds to its own in realtime mode (while the run goes and after it)
FIGURES_NICENESS = 19


class UsageError(Exception):
    """A user mistake outside the parameter file (paths, options)."""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--params-file", metavar="F", help="ROS 2 parameter file (default: built-in defaults = config/avc.yaml)"
    )
    p.add_argument(
        "--set",
        metavar="NODE.PARAM=VALUE",
        action="append",
        default=[],
        help="override one parameter, e.g. plant_node.disturbance_phase=0.5 (repeatable)",
    )
    p.add_argument("--out", metavar="DIR", help="output directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _figures_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--figures",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write the PNG figures (default: yes; --no-figures for scripted use: the metrics only)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="avc", description="Active vibration control with on-line algebraic identification."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("sim", help="offline closed-loop simulation of section 6 (Fig. 4)")
    _common(p)
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="simulated time in s (default 20)")
    _figures_option(p)
    p.set_defaults(func=cmd_sim, out_default="results/sim")
    p = sub.add_parser("run", help="section 6 through the node graph: plant, identifier, controller, recorder")
    _common(p)
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="timing mode (default: the parameter file's)")
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="simulated time in s (default 20)")
    p.add_argument("--bag", metavar="DIR", help="bag directory to record (default: OUT/bag)")
    p.add_argument("--timeout", type=float, metavar="S", help="give up after this much wall time (default: generous)")
    _figures_option(p)
    p.add_argument(
        "--layout",
        choices=("composed", "processes"),
        help="composed: plant and controller in one process (loop_container), the default; processes: one each",
    )
    _live_options(p, "also run live_node: the graph on a Foxglove WebSocket server")
    p.add_argument(
        "--place",
        action="append",
        default=[],
        metavar="NODE=NETNS",
        help="start NODE (plant, identifier, controller, recorder, live or *_node) inside that network namespace "
        "(ip netns exec; repeatable or comma-separated); see docs/multihost.md",
    )
    p.add_argument(
        "--off-loop-transport",
        choices=(AUTO, *TRANSPORTS),
        default=AUTO,
        help="how the recorder and the live node receive: udp (UDP over loopback: a frozen recorder never holds the "
        "loop back), shm (shared memory with Fast DDS's frozen-reader check off: a frozen recorder held the loop "
        "back in 3 of 10 stalled realtime runs) or auto (the default: udp in realtime, shm in lockstep); see "
        "docs/running.md, process faults",
    )
    p.set_defaults(func=cmd_run, out_default="results/run")
    p = sub.add_parser("analyze", help="metrics and figures of a recording (no ROS needed)")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--out", metavar="DIR", help="output directory (default: results/analyze)")
    p.add_argument("--params-file", metavar="F", help="parameters to assume when the bag has none stored")
    _figures_option(p)
    p.set_defaults(func=cmd_analyze, out_default="results/analyze")
    p = sub.add_parser("replay", help="publish a recording's messages with their recorded timing")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="speed relative to the recording (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)")
    p.add_argument("--remap", action="append", default=[], metavar="FROM:=TO", help="rename a topic (repeatable)")
    p.add_argument("--clock", action="store_true", help="publish /clock from the recorded times")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument(
        "--wait-for-subscribers", type=int, default=0, metavar="N", help="start once N nodes subscribe (default 0)"
    )
    p.add_argument(
        "--lossless",
        action="store_true",
        help="a reader that falls behind slows the replay instead of losing samples (waits for acknowledgements)",
    )
    p.add_argument(
        "--into-run",
        action="store_true",
        help="publish even into a ROS domain an avc run holds (the replay then takes over that run's topics)",
    )
    _live_options(p, "serve the recording to Foxglove (WebSocket) with its recorded timing, instead of publishing")
    p.add_argument(
        "--wait-for-client", type=int, nargs="?", const=1, default=0, metavar="N",
        help="with --live: start once N clients (default 1) have subscribed; exit 3 if a client missed messages",
    )  # fmt: skip
    p.add_argument(
        "--live-time", choices=("receive", "sample"), default="receive",
        help="with --live: log times are the recorded receive times (default) or the sample time, also sent "
        "as the server's time",
    )  # fmt: skip
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("bag", help="inspect or recover a recording")
    bag_sub = p.add_subparsers(dest="bag_command", required=True, metavar="ACTION")
    q = bag_sub.add_parser("info", help="topics, types, message counts and duration of a recording")
    q.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    q.set_defaults(func=cmd_bag_info)
    q = bag_sub.add_parser("recover", help="copy what survives of a damaged recording into a new, finished bag")
    q.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    q.add_argument("--out", metavar="DIR", help="the new bag directory (default: BAG-recovered)")
    q.set_defaults(func=cmd_bag_recover)
    p = sub.add_parser("ecp-target", help="the reference real-time target: the simulated plant behind UDP")
    _common(p)
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="s of target time; 0 = until Ctrl-C")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="drop each packet with probability P")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="delay every state packet by S s")
    p.add_argument("--jitter", type=float, default=0.0, metavar="S", help="add a uniform 0..S s delay (reorders)")
    p.add_argument("--silent-after", type=float, default=0.0, metavar="S", help="stop sending after S s; 0 = never")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument(
        "--pair",
        choices=("configured", "first"),
        default="configured",
        help="take commands only from the configured host address (default) or from the first enabling sender",
    )
    p.set_defaults(func=cmd_ecp_target, out_default="results/ecp-target")
    p = sub.add_parser(
        "conformance",
        help="check a plant driver, a disturbance estimator or a control law against the interface and its rules",
    )
    _common(p)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--driver", metavar="NAME", help="sim, udp or a registered driver")
    which.add_argument(
        "--estimator", metavar="NAME", help="algebraic, algebraic_ekf, ... or an estimator registered by a plug-in"
    )
    which.add_argument("--law", metavar="NAME", help="chapter, robust, ... or a control law registered by a plug-in")
    p.add_argument(
        "--with-target",
        action="store_true",
        help="udp: start the reference target (avc ecp-target) for the run; add fault injection with --target-args",
    )
    p.add_argument("--target-args", default="", metavar="ARGS", help='e.g. "--drop 0.01 --jitter 0.0005"')
    p.set_defaults(func=cmd_conformance, out_default="results/conformance")
    p = sub.add_parser("sweep", help="run a sweep spec's cases (avc sim each) in parallel; worst / median per set")
    p.add_argument("spec", metavar="FILE", help="sweep spec, e.g. config/scenarios/all.yaml")
    _common(p)
    p.add_argument("--duration", type=float, metavar="S", help="simulated time of every case (default: the spec's)")
    p.add_argument("--workers", type=int, metavar="N", help="process-pool size (default: the CPUs)")
    p.add_argument(
        "--max-cases", type=int, default=None, metavar="N", help="refuse a spec of more cases (default 10000)"
    )
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="run on this Dask distributed scheduler (pip install avc_ros[dask])"
    )
    p.set_defaults(func=cmd_sweep, out_default="results/sweep")
    p = sub.add_parser("identify-msd", help="algebraic identification of m, c, k of section 2 (Fig. 1)")
    _common(p)
    p.set_defaults(func=cmd_identify_msd, out_default="results/identify-msd")
    p = sub.add_parser("identify-plant", help="identify m1, m2, k1, k2, k1p, k2p, c1, c2 and the Coulomb forces")
    _common(p)
    p.add_argument("--driver", metavar="NAME", help="plant driver of the excitation run: sim, udp or a registered one")
    p.add_argument("--duration", type=float, default=25.0, metavar="S", help="s of excitation (default 25)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="timing mode (default: the parameter file's)")
    p.add_argument("--layout", choices=("composed", "processes"), help="as avc run's")
    p.add_argument("--from-bag", metavar="BAG", help="identify from this recording instead of running the excitation")
    p.set_defaults(func=cmd_identify_plant, out_default="results/identify-plant")
    return parser


def _out_dir(args) -> Path:
    out = Path(args.out or args.out_default)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot create the output directory: {e.strerror}") from None
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, list) and all(isinstance(f, dict) and "fault" in f for f in v):  # metrics["faults"]
        return ", ".join(f"{f['fault']} x {f['count']}" for f in v) or "none"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def print_table(title: str, metrics: dict) -> None:
    """The metrics as a two-column table on stdout."""
    from rich.console import Console

    Console(width=100).print(_metrics_table(title, metrics))


def render_table(title: str, metrics: dict) -> str:
    """What :func:`print_table` prints, as text (rendered now, printed later)."""
    from rich.console import Console

    console = Console(width=100)
    with console.capture() as captured:
        console.print(_metrics_table(title, metrics))
    return captured.get()


def _metrics_table(title: str, metrics: dict):
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in metrics.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                if key == "recording_gaps":
                    label = f"{key} {sub}"
                else:
                    label = f"{key} @ {sub}" + ("" if sub == "end" else " s")
                table.add_row(label, _fmt(v))
        else:
            table.add_row(key, _fmt(value))
    return table


def _progress(quiet: bool, label: str):
    """(callback, context manager) for a rich progress bar on stderr, or a no-op."""
    if quiet or not sys.stderr.isatty():
        import contextlib

        return None, contextlib.nullcontext()
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn(label), BarColumn(), TimeRemainingColumn(), console=Console(stderr=True), transient=True)
    task = prog.add_task(label, total=1)

    def callback(done, total):
        prog.update(task, completed=done, total=total)

    return callback, prog


def cmd_sim(args) -> int:
    from ..drivers.base import DriverError

    _positive(args.duration, "--duration")
    cfg = load_config(args.params_file, args.set)
    check_duration(args.duration, "--duration", cfg.section("plant_node")["sample_period"])
    out = _out_dir(args)
    callback, ctx = _progress(args.quiet, "simulating")
    try:
        with ctx:
            metrics, result, uncontrolled = run_sim(cfg, args.duration, callback)
    except (SimulationDiverged, DriverError) as e:  # no metrics, no files from numbers that are not finite
        print(f"avc sim: failed: {e}", file=sys.stderr)
        return EXIT_FAILURE
    plant = cfg.simulated_plant()
    series = dict(result.series)
    series["x1_uncontrolled"] = uncontrolled.series["x1"]
    with writing(out / "timeseries.npz"):
        np.savez_compressed(out / "timeseries.npz", **series)
    write_metrics(out / "metrics.json", metrics)
    print_table("avc sim: section 6 scenario", metrics)  # the answer first, the figures after it
    status = _report_faults("avc sim", metrics, out)
    if not args.figures:
        print(f"wrote {out}/metrics.json, timeseries.npz")
        return status
    from ..analysis import plotting  # matplotlib: only when there are figures to draw

    omega, amp = plant["disturbance_frequency"], plant["disturbance_amplitude"]
    plotting.figure4(series, out / "fig4.png", omega, amp)
    plotting.identification_error(
        series, out / "identification_error.png", omega, amp, cfg.section("identifier_node").get("start_time", 0.0)
    )
    print(f"wrote {out}/metrics.json, timeseries.npz, fig4.png, identification_error.png")
    return status


def _report_faults(command: str, metrics: dict, out: Path) -> int:
    """One stderr line per fault of ``metrics["faults"]``; EXIT_FAULT if there is any, else 0."""
    for f in metrics.get("faults") or ():
        print(f"{command}: fault: {f['fault']} x {f['count']}: {f['detail']}", file=sys.stderr)
    if metrics.get("faults"):
        print(
            f"{command}: the run completed with faults (exit status {EXIT_FAULT}); see {out}/metrics.json",
            file=sys.stderr,
        )
        return EXIT_FAULT
    return 0


def _positive(value: float, option: str) -> None:
    if not (value > 0 and math.isfinite(value)):
        raise UsageError(f"{option} {value}: must be a positive number of seconds")


def cmd_run(args) -> int:
    from .graph import GraphBusy, GraphError, GraphInterrupted, GraphUsage, run_graph

    check_duration(args.duration, "--duration")  # the plant's stamps must hold the whole run
    overrides = list(args.set) + [f"plant_node.duration={args.duration}"]
    if args.mode:
        overrides.append(f"all.timing_mode={args.mode}")
    cfg = load_config(args.params_file, overrides)
    out = _out_dir(args)
    bag_path = Path(args.bag) if args.bag else out / "bag"
    if bag_path.exists():
        raise UsageError(f"--bag {bag_path}: exists already; choose a new bag directory or remove it")
    timeout = args.timeout or 60.0 + 10.0 * args.duration
    drawer = None
    if args.figures:  # the figures' process imports matplotlib while the run goes; in realtime at nice 19, in the
        # CPU the run's nodes leave (at normal priority it cost a 1.2 s realtime run's identifier 40-120 of its
        # states). A lockstep run's results do not depend on its speed, and there it is ready when the run ends
        from ..analysis.analyze import FigureProcess

        realtime = cfg.section("plant_node")["timing_mode"] == "realtime"
        drawer = FigureProcess(niceness=FIGURES_NICENESS if realtime else 0)
    try:
        run = run_graph(
            cfg,
            out,
            bag_path,
            timeout,
            layout=args.layout or ("processes" if args.place else None),  # placed nodes: a process each
            announce=lambda text: print(f"avc run: {text}"),
            live_port=args.live_port if args.live else None,
            place=_placement(args.place),
            off_loop_transport=args.off_loop_transport,
        )
    except (GraphBusy, GraphUsage) as e:  # another run's domain, or a user's mistake that a node found
        _close(drawer)
        said = "ended early" if isinstance(e, GraphInterrupted) else "cannot start"
        print(f"avc run: {said}: {e}", file=sys.stderr)
        if isinstance(e, GraphInterrupted) and bag_path.exists():
            print(f"avc run: what was recorded is in {bag_path}; logs in {out}/logs", file=sys.stderr)
        return EXIT_USAGE
    except GraphError as e:
        _close(drawer)
        print(f"avc run: failed: {e}", file=sys.stderr)
        if bag_path.exists():
            print(f"avc run: what was recorded is in {bag_path}; logs in {out}/logs", file=sys.stderr)
        return EXIT_FAILURE
    except BaseException:
        _close(drawer)
        raise
    extra = {
        "realtime_factor": args.duration / run.wall_time,
        "wall_time": run.wall_time,
        "mode": cfg.section("plant_node")["timing_mode"],
        "layout": run.layout,
        "domain_id": run.domain_id,
    }
    metrics = _analyze(bag_path, out, extra=extra, sent=run.sent, figures=args.figures, drawer=drawer)
    gaps = metrics.get("recording_gaps")
    if gaps:
        lost = ", ".join(f"{topic} {n}" for topic, n in gaps.items())
        print(f"avc run: WARNING: the recording misses messages the nodes sent: {lost}", file=sys.stderr)
    for c in metrics.get("parameter_changes") or ():
        said = f"{c['node']} {c['parameter']} = {c['value']!r}"
        print(f"avc run: parameter set at {c['t']:.3f} s of the recording: {said}", file=sys.stderr)
    if gaps and not metrics.get("faults"):
        print(
            f"avc run: the run completed with faults (exit status {EXIT_FAULT}); see {out}/metrics.json",
            file=sys.stderr,
        )
        return EXIT_FAULT
    return _report_faults("avc run", metrics, out)


def cmd_analyze(args) -> int:
    out = _out_dir(args)
    _analyze(args.bag, out, args.params_file, figures=args.figures)
    return 0


def _close(drawer) -> None:
    if drawer is not None:
        drawer.close()


def _analyze(path, out: Path, fallback_params=None, extra=None, figures=True, sent=None, drawer=None) -> dict:
    """analysis.analyze, then the table and the list of files written; ``sent``: the nodes' final sent counts;
    ``drawer``: the figure process, if the caller started it. The table is printed as soon as the metrics are
    known, while the figures are still being drawn."""
    from ..analysis.analyze import analyze
    from ..bag import BagError

    title = f"avc analyze: {path}"

    def show(m):
        sys.stdout.write(render_table(title, m))
        sys.stdout.flush()

    try:
        metrics, written, warnings = analyze(path, out, fallback_params, extra, figures, show, sent, drawer)
    except BagError as e:
        raise UsageError(str(e)) from None
    for line in warnings:
        print(f"avc analyze: {line}", file=sys.stderr)
    print(f"wrote {out}/" + ", ".join(written))
    return metrics


def _placement(items) -> dict[str, str]:
    """``["plant=A,controller=B"]`` -> {"plant_node": "A", "controller_node": "B"}; a bad item is a UsageError."""
    import re

    known = ("recorder_node", "identifier_node", "controller_node", "plant_node", "live_node")
    out = {}
    for item in (i.strip() for text in items for i in text.split(",")):
        if not item:
            continue
        node, sep, ns = item.partition("=")
        node = node.strip() if node.strip().endswith("_node") else node.strip() + "_node"
        if not sep or node not in known or not re.fullmatch(r"[A-Za-z0-9_.-]+", ns.strip()):
            raise UsageError(
                f"--place {item!r}: expected NODE=NETNS with NODE one of {', '.join(n[:-5] for n in known)} "
                "and the name of a network namespace (ip netns list)"
            )
        out[node] = ns.strip()
    return out


def _live_options(p, text: str) -> None:
    p.add_argument("--live", action="store_true", help=text)
    p.add_argument("--live-port", type=int, default=8765, metavar="P", help="its TCP port (default 8765; 0 = any)")


def cmd_replay(args) -> int:
    from rclpy.parameter import Parameter

    from ..nodes import replay_node

    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise UsageError(f"--rate {args.rate}: must be a positive number")
    if args.live:
        return _replay_live(args)
    if args.wait_for_client or args.live_time != "receive":
        raise UsageError("--wait-for-client and --live-time apply to --live (publishing into a graph: "
                         "--wait-for-subscribers N)")  # fmt: skip
    if args.wait_for_subscribers < 0:
        raise UsageError(f"--wait-for-subscribers {args.wait_for_subscribers}: must be >= 0")
    overrides = [
        Parameter("bag", value=str(args.bag)),
        Parameter("rate", value=float(args.rate)),
        Parameter("topics", value=",".join(args.topics or [])),
        Parameter("remap", value=",".join(args.remap)),
        Parameter("clock", value=bool(args.clock)),
        Parameter("loop", value=bool(args.loop)),
        Parameter("wait_for_subscribers", value=int(args.wait_for_subscribers)),
        Parameter("into_run", value=bool(args.into_run)),
        Parameter("lossless", value=bool(args.lossless)),
    ]
    return replay_node.main(["avc replay"], overrides)


def _replay_live(args) -> int:
    """``avc replay --live``: the recording's messages to Foxglove on their recorded receive times (no ROS)."""
    from ..analysis.analyze import config_of
    from ..bag import read_recording
    from ..net import live

    if args.topics or args.remap or args.clock or args.wait_for_subscribers:
        raise UsageError("--live serves every recorded topic as recorded: --topics, --remap, --clock and "
                         "--wait-for-subscribers apply to publishing into a graph")  # fmt: skip
    if args.wait_for_client < 0:
        raise UsageError(f"--wait-for-client {args.wait_for_client}: must be >= 0")
    rec = _bag_error(read_recording, args.bag)
    try:
        cfg, stored = config_of(rec)
    except Exception:  # noqa: BLE001 -- no reference channel without valid stored parameters
        stored = False
    try:
        bridge = live.LiveBridge(port=args.live_port, reference=live.reference_of_config(cfg) if stored else None,
                                 topics_first=_bag_error(live.recording_topics, rec),
                                 time_base=args.live_time)  # fmt: skip
    except live.LiveError as e:
        raise UsageError(f"--live-port {args.live_port}: {e}") from None
    protocols = " or ".join(live.SUBPROTOCOLS)
    print(f"avc replay: serving {args.bag} on ws://127.0.0.1:{bridge.bound_port} (Foxglove, {protocols})")
    if args.wait_for_client:
        print(f"avc replay: waiting for {args.wait_for_client} client(s) to subscribe")
    sys.stdout.flush()
    try:
        passes = live.serve_recording(bridge, rec, args.rate, args.loop, wait_for=args.wait_for_client)
    except KeyboardInterrupt:
        passes = None
    finally:
        counts = bridge.counts()
        report = bridge.client_report()
        lost = bridge.due() - bridge.sent()
        bridge.close()
    print("avc replay: " + ("stopped" if passes is None else f"served {passes} time(s)") + "; " +
          ", ".join(f"{k} {v}" for k, v in counts.items() if k.startswith("forwarded")))  # fmt: skip
    print(f"avc replay: {report}")
    if passes is None:
        return EXIT_INTERRUPTED
    if args.wait_for_client and lost > 0:  # asked to wait for its clients: a client that missed messages is a fault
        print(f"avc replay: {lost} message(s) due to the clients were not sent (a client stopped reading)",
              file=sys.stderr)  # fmt: skip
        return EXIT_FAULT
    return 0


def _bag_error(fn, *a):
    from ..bag import BagError

    try:
        return fn(*a)
    except BagError as e:
        raise UsageError(str(e)) from None


def cmd_bag_info(args) -> int:
    from ..bag import bag_info

    for line in _bag_error(bag_info, args.bag).lines():
        print(line)
    return 0


def cmd_bag_recover(args) -> int:
    from ..bag import recover, recovery_report

    src = Path(args.bag)
    dst = Path(args.out) if args.out else src.with_name(src.stem + "-recovered")
    rec = _bag_error(recover, src, dst)
    for line in recovery_report(rec, dst):
        print(line)
    return 0


def _target_faults(args):
    from ..drivers.ecp_target import Faults

    if not 0.0 <= args.drop <= 1.0:
        raise UsageError(f"--drop {args.drop}: must be a probability between 0 and 1")
    for name in ("delay", "jitter", "silent_after", "duration"):
        v = getattr(args, name)
        if not (v >= 0 and math.isfinite(v)):
            raise UsageError(f"--{name.replace('_', '-')} {v}: must be a number of seconds >= 0")
    if args.duration:
        check_duration(args.duration, "--duration")  # the target's sample times must fit the stamps
    return Faults(args.drop, args.delay, args.jitter, args.silent_after, args.seed)


def cmd_ecp_target(args) -> int:
    from ..drivers.base import DriverError
    from ..drivers.ecp_target import EcpTarget

    faults = _target_faults(args)
    # the target speaks the udp driver's protocol: its addresses and ports are that driver's parameters
    # and it simulates the plant: the file's simulated bench (Config.simulated_plant), as the udp run's truth
    plant = load_config(args.params_file, ["plant_node.driver=udp", *args.set]).simulated_plant()
    try:
        target = EcpTarget(plant, plant["udp_target_port"], plant["udp_local_port"], faults, pair=args.pair)
    except DriverError as e:
        raise UsageError(str(e)) from None
    print(
        f"ecp-target: {plant['udp_target_host']}:{plant['udp_target_port']} -> host port {plant['udp_local_port']}, "
        f"h = {plant['sample_period']} s, drop {faults.drop}, delay {faults.delay} s, jitter {faults.jitter} s, "
        + ("authenticated (udp_key_file)" if target.key else "not authenticated"),
        flush=True,
    )
    import signal

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    stats = target.run(args.duration, should_stop=lambda: bool(stop))
    print(
        f"ecp-target: {stats.samples} samples, {stats.sent} states sent ({stats.dropped_states} dropped), "
        f"{stats.commands} commands ({stats.dropped_commands} dropped, {stats.stale_commands} stale, "
        f"{stats.ahead_commands} beyond the sequence window, {stats.unauthenticated_commands} unauthenticated, "
        f"{stats.foreign_commands} from another sender refused), "
        f"{stats.zero_force_samples} samples at zero force ({stats.late_stamped_samples} for a command answering a "
        f"state older than the watchdog's timeout), {stats.overruns} overruns",
        flush=True,
    )
    return 0


def cmd_conformance(args) -> int:
    import shlex
    import subprocess
    import time

    if args.estimator is not None:
        return _estimator_conformance(args)
    if args.law is not None:
        return _law_conformance(args)
    from ..checks.conformance import run_checks
    from ..drivers import available
    from .graph import graph_environment

    # the driver's own parameters join the plant section; an unknown driver fails its checks, by name
    selected = [f"plant_node.driver={args.driver}"] if args.driver in available() else []
    cfg = load_config(args.params_file, [*args.set, *selected])
    plant = cfg.section("plant_node")
    target = None
    if args.with_target:
        cmd = [sys.executable, "-m", "avc_ros", "ecp-target", *shlex.split(args.target_args)]
        if args.params_file:
            cmd += ["--params-file", args.params_file]
        for item in args.set:
            cmd += ["--set", item]
        target = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=graph_environment()
        )
        time.sleep(1.0)
        if target.poll() is not None:
            raise UsageError(f"--with-target: avc ecp-target exited: {target.stderr.read().strip()}")
    try:
        checks = run_checks(args.driver, plant)
    finally:
        if target is not None:
            target.terminate()
            target.wait(timeout=10)
    return _conformance_report(args, "driver", args.driver, checks)


def _estimator_conformance(args) -> int:
    from ..checks.estimator_conformance import run_estimator_checks
    from ..core import scenario
    from ..core.estimator import available

    if args.estimator not in available():
        raise UsageError(f"--estimator {args.estimator}: no such estimator (known: {', '.join(sorted(available()))})")
    cfg = load_config(args.params_file, [*args.set, f"identifier_node.method={args.estimator}"])
    section = cfg.section("identifier_node")
    model = scenario.model_parameters(section)
    checks = run_estimator_checks(args.estimator, model, section["sample_period"], section)
    return _conformance_report(args, "estimator", args.estimator, checks)


def _law_conformance(args) -> int:
    from ..checks.law_conformance import run_law_checks
    from ..core.control import registry

    if args.law not in registry.available():
        raise UsageError(f"--law {args.law}: no such control law (known: {', '.join(sorted(registry.available()))})")
    cfg = load_config(args.params_file, [*args.set, f"controller_node.scheme={args.law}"])
    section = cfg.section("controller_node")
    checks = run_law_checks(args.law, section, section["sample_period"])
    return _conformance_report(args, "control law", args.law, checks)


def _conformance_report(args, kind: str, name: str, checks) -> int:
    """The checks' table, conformance.json, and exit status 1 if any failed."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"avc conformance: {kind} {name}")
    for col in ("check", "result", "detail"):
        table.add_column(col)
    for chk in checks:
        table.add_row(chk.name, "pass" if chk.passed else "FAIL", chk.detail)
    Console(width=160).print(table)
    out = _out_dir(args)
    report = {kind: name, "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in checks]}
    with writing(out / "conformance.json"):
        (out / "conformance.json").write_text(json.dumps(report, indent=2) + "\n")
    failed = [c.name for c in checks if not c.passed]
    print(
        f"{len(checks) - len(failed)} of {len(checks)} checks passed"
        + (f"; failed: {', '.join(failed)}" if failed else "")
        + f"; wrote {out}/conformance.json"
    )
    return EXIT_FAILURE if failed else 0


def sweep_tables(doc: dict) -> str:
    """The worst / median table of each set of a sweep's report, as text."""
    import io

    from rich.console import Console
    from rich.table import Table

    from ..offline.sweep import NEVER, label_of

    console = Console(file=io.StringIO(), width=120)
    for name, body in doc["sets"].items():
        n, failed = len(body["cases"]), len(body["summary"].get("failed", []))
        title = f"{name}: {n} case{'s' if n != 1 else ''}" + (f", {failed} failed (not in the table)" if failed else "")
        if body["description"]:
            title += f" ({body['description']})"
        table = Table(title=title)
        for col, justify in (("metric", "left"), ("worst", "right"), ("median", "right"), ("worst case", "left")):
            table.add_column(col, justify=justify)
        for key, row in body["summary"].items():
            if key == "failed":
                continue
            never = row["worst"] is None and row["none"] and key in NEVER
            worst = "never" if never else _fmt(row["worst"])
            table.add_row(label_of(key), worst, _fmt(row["median"]), row["worst_case"] or "-")
        console.print(table)
    return console.file.getvalue()


def cmd_sweep(args) -> int:
    from ..offline import sweep

    if args.duration is not None:
        check_duration(args.duration, "--duration")  # and every case's against the memory: sweep.load_spec
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    try:
        max_cases = sweep.MAX_CASES if args.max_cases is None else args.max_cases
        if max_cases < 1:
            raise UsageError(f"--max-cases {max_cases}: must be at least 1")
        sets = sweep.load_spec(args.spec, args.params_file, args.set, args.duration, max_cases=max_cases)
        out = _out_dir(args)
        total = sum(len(s.cases) for s in sets)
        with sweep.executor(args.scheduler, args.workers) as (pool, where):
            print(f"avc sweep: {total} cases in {len(sets)} sets from {args.spec}, on a {where}", flush=True)
            callback, ctx = _progress(args.quiet, "sweeping")
            with ctx:
                by_set, wall = sweep.run_sweep(sets, pool, callback)
    except sweep.SweepError as e:
        raise UsageError(str(e)) from None
    doc = sweep.report(sets, by_set, {"spec": str(args.spec), "executor": where, "wall_time": wall})
    print(sweep_tables(doc), end="")
    failed = [(name, r) for name, rs in by_set.items() for r in rs if "error" in r]
    for name, r in failed:
        print(f"avc sweep: {name} / {r['name']} failed: {r['error']}", file=sys.stderr)
    write_metrics(out / "sweep.json", doc)
    print(f"{total - len(failed)} of {total} cases in {wall:.1f} s; wrote {out}/sweep.json")
    return EXIT_FAILURE if failed else 0


def cmd_identify_msd(args) -> int:
    from ..analysis import plotting

    cfg = load_config(args.params_file, args.set)
    msd = cfg.section("msd")
    check_duration(msd["duration"], "msd.duration", msd["sample_period"])
    out = _out_dir(args)
    metrics, series = run_identify_msd(msd)
    with writing(out / "timeseries.npz"):
        np.savez_compressed(out / "timeseries.npz", **series)
    write_metrics(out / "metrics.json", metrics)
    theta = np.column_stack((series["m_e"], series["c_e"], series["k_e"]))
    plotting.figure1(series["t"], theta, series["det"], (msd["m"], msd["c"], msd["k"]), out / "fig1.png")
    print_table("avc identify-msd: section 2 scenario", metrics)
    print(f"wrote {out}/metrics.json, timeseries.npz, fig1.png")
    return 0


def cmd_identify_plant(args) -> int:
    from .identify_plant import command

    _positive(args.duration, "--duration")
    return command(args, _out_dir(args))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UsageError, BagError) as e:  # BagError includes OutputError (a full disk, a bad path)
        print(f"avc: error: {error_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        # the command is over: a further Ctrl-C (a user pressing it again) must not turn the exit status into
        # death by SIGINT while the interpreter exits
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("avc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
