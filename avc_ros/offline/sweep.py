"""``avc sweep``: run sets of ``avc sim`` cases in parallel and summarise each set (worst / median).

A sweep spec (YAML, documented in config/scenarios/README.md) names a base parameter file and sets of cases;
each case is a list of ``NODE.PARAM: value`` overrides. Every case is run by :func:`avc_ros.offline.scenarios.run_sim`
on the Config built from the base file plus its overrides, so that a case's numbers are those of
``avc sim --params-file BASE --set ...`` for the same overrides (each case records that command line).

The cases run through a :class:`concurrent.futures.Executor`: a process pool by default, or a Dask
distributed cluster (``Client(address).get_executor()``) with a scheduler address; Dask is an optional extra
(``pip install avc_ros[dask]``). Library code: no printing; the CLI prints the tables.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import statistics
import sys
import time
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import Config, ConfigError, load_config, override_value, read_yaml
from .scenarios import check_duration

DEFAULT_DURATION = 20.0
#: the most cases one sweep runs (``avc sweep --max-cases``): each is built and checked before any runs
MAX_CASES = 10_000
SPEC_KEYS = {"base", "duration", "set", "include", "sets"}
SET_KEYS = {"description", "duration", "set", "grid", "cases"}
CASE_KEYS = {"name", "set"}

#: The rows of a set's table: (path into metrics.json, label, which end is worse). A reconverge time of None
#: means "never" (the worst); any other None (a window the run did not reach) is left out and counted.
SUMMARY = (
    (("tracking_err_max_steady_true",), "steady tracking max, true x1 (m)", max),
    (("tracking_err_max_steady",), "steady tracking max, measured (m)", max),
    (("tracking_err_rms_steady_true",), "steady tracking rms, true x1 (m)", max),
    (("attenuation_db_true",), "attenuation, true x1 (dB)", min),
    (("attenuation_db",), "attenuation, measured (dB)", min),
    (("omega_rel_err", "0.3"), "omega rel. error at 0.3 s", max),
    (("omega_rel_err", "1.0"), "omega rel. error at 1 s", max),
    (("omega_rel_err", "5.0"), "omega rel. error at 5 s", max),
    (("omega_rel_err", "end"), "omega rel. error at the end", max),
    (("amplitude_rel_err", "1.0"), "F0 rel. error at 1 s", max),
    (("amplitude_rel_err", "end"), "F0 rel. error at the end", max),
    (("reconverge_time_50um",), "re-convergence to 50 um (s)", max),
    (("reconverge_time_10um",), "re-convergence to 10 um (s)", max),
    (("u_max_abs",), "max |u| (N)", max),
    (("x1_oscillation_rms_controlled_true",), "x1 oscillation rms, true (m)", max),
)
NEVER = ("reconverge_time_50um", "reconverge_time_10um")


class SweepError(Exception):
    """A user mistake (the spec, an option, a missing extra): one line naming the file, key and value."""


@dataclass
class Case:
    """One run: its set and name, the overrides (``NODE.PARAM`` -> value) on top of the base, its duration."""

    set: str
    name: str
    overrides: dict[str, Any]
    duration: float
    base: str | None
    config: Config = field(repr=False, default=None)
    cli: tuple[str, ...] = ()  # the command line's --set items, applied after the overrides

    def command(self) -> str:
        """The ``avc sim`` command line that runs this case alone."""
        parts = ["avc sim"]
        if self.base:
            parts.append(f"--params-file {self.base}")
        parts.append(f"--duration {self.duration:g}")
        parts += [f"--set {k}={_scalar(v)}" for k, v in self.overrides.items()]
        parts += [f"--set {item}" for item in self.cli]
        return " ".join(parts)


@dataclass
class SetSpec:
    name: str
    description: str
    cases: list[Case]


def _scalar(v) -> str:
    """A value as ``--set`` reads it back (YAML): floats round-trip, booleans are true/false."""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _mapping(value, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepError(f"{where} = {value!r}: expected a mapping")
    return value


def _duration(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value > 0 and math.isfinite(value)):
        raise SweepError(f"{where} = {value!r}: expected a positive number of seconds")
    return float(value)


def _overrides(value, where: str) -> dict[str, Any]:
    out = {}
    for key, v in _mapping(value, where).items():
        section, dot, name = str(key).rpartition(".")
        if not dot or not section or not name:
            raise SweepError(f"{where}.{key}: expected NODE.PARAM as the key, for example plant_node.m1")
        out[str(key)] = v
    return out


def _read(path: Path, seen: tuple[Path, ...]) -> dict:
    if path.resolve() in seen:
        raise SweepError(f"{path}: includes itself (through {' -> '.join(str(p) for p in seen)})")
    data = read_yaml(path, "the sweep spec", "a sweep spec", SweepError)
    if not isinstance(data, dict):
        raise SweepError(f"{path}: expected a mapping with 'sets' (and optionally base, duration, set, include)")
    unknown = sorted(set(map(str, data)) - SPEC_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(SPEC_KEYS))})")
    return data


def load_spec(
    path: str | Path,
    params_file: str | None = None,
    overrides: list[str] = (),
    duration: float | None = None,
    _seen: tuple[Path, ...] = (),
    max_cases: int = MAX_CASES,
) -> list[SetSpec]:
    """The sets of the sweep spec at ``path`` with every case's Config built and checked.

    ``params_file`` replaces the spec's ``base``; ``overrides`` (``NODE.PARAM=VALUE``, as ``--set``) apply to
    every case, last; ``duration`` (s) replaces every case's. Raises SweepError or ConfigError (one line naming
    the file, the key and the value) before anything runs: also for more than ``max_cases`` cases in all
    (counted before any is built) and for a case whose duration cannot run (the stamps' range, the memory).
    """
    path = Path(path)
    data = _read(path, _seen)
    cli = cli_entries(list(overrides))
    seen = (*_seen, path.resolve())
    sets: list[SetSpec] = []
    for i, inc in enumerate(data.get("include") or []):
        if not isinstance(inc, str):
            raise SweepError(f"{path}: include[{i}] = {inc!r}: expected a file name")
        sets += load_spec(path.parent / inc, params_file, overrides, duration, seen, max_cases - _count(sets))
    base = data.get("base")
    if base is not None and not isinstance(base, str):
        raise SweepError(f"{path}: base = {base!r}: expected a parameter file name")
    base_path = params_file or (os.path.normpath(path.parent / base) if base else None)
    base_cfg = load_config(base_path)  # names the base file if it is bad
    file_duration = _duration(data["duration"], f"{path}: duration") if "duration" in data else DEFAULT_DURATION
    common = _overrides(data.get("set"), f"{path}: set")
    body = data.get("sets")
    if body is None and sets:
        body = {}  # a spec of includes only
    if not isinstance(body, dict) or not (body or sets):
        raise SweepError(f"{path}: sets = {body!r}: expected a mapping of set names to sets")
    for name, spec in body.items():
        where = f"{path}: sets.{name}"
        spec = _mapping(spec, where)
        unknown = sorted(set(map(str, spec)) - SET_KEYS)
        if unknown:
            raise SweepError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(SET_KEYS))})")
        set_duration = _duration(spec["duration"], f"{where}.duration") if "duration" in spec else file_duration
        set_common = _overrides(spec.get("set"), f"{where}.set")
        grid = _overrides(spec.get("grid"), f"{where}.grid")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise SweepError(f"{where}.grid.{key} = {values!r}: expected a non-empty list of values")
        explicit = spec.get("cases")
        if explicit is None:
            explicit = [{"name": str(name)}] if not grid else [{"name": ""}]
        if not isinstance(explicit, list) or not explicit:
            raise SweepError(f"{where}.cases = {explicit!r}: expected a non-empty list of cases")
        n = len(explicit) * math.prod(len(v) for v in grid.values())
        if _count(sets) + n > max_cases:
            shape = " x ".join(str(len(v)) for v in grid.values()) or "1"
            raise SweepError(
                f"{where}: {n:,} cases ({len(explicit)} x a grid of {shape}), {_count(sets) + n:,} in all: "
                f"more than the {max_cases:,} one sweep runs (--max-cases)"
            )
        cases: list[Case] = []
        names = set()
        for j, case in enumerate(explicit):
            cwhere = f"{where}.cases[{j}]"
            case = _mapping(case, cwhere)
            unknown = sorted(set(map(str, case)) - CASE_KEYS)
            if unknown:
                raise SweepError(f"{cwhere}: unknown key {unknown[0]!r} (known: name, set)")
            case_set = _overrides(case.get("set"), f"{cwhere}.set")
            for point in itertools.product(*grid.values()) if grid else [()]:
                grid_set = dict(zip(grid, point, strict=True))
                label = ", ".join(f"{k.rpartition('.')[2]}={_scalar(v)}" for k, v in grid_set.items())
                case_name = ", ".join(p for p in (str(case.get("name", "")), label) if p) or f"case {j}"
                if case_name in names:
                    raise SweepError(f"{cwhere}: two cases named {case_name!r} in set {name!r}")
                names.add(case_name)
                merged = {**common, **set_common, **case_set, **grid_set}
                cfg = _config(base_cfg, merged, cli, f"{cwhere} ({case_name})")
                d = duration or set_duration
                check_duration(d, f"{cwhere} ({case_name}): duration", cfg.values["plant_node"]["sample_period"])
                cases.append(Case(str(name), case_name, merged, d, base_path, cfg, tuple(overrides)))
        if any(s.name == str(name) for s in sets):
            raise SweepError(f"{where}: a set of this name exists already (from an include)")
        sets.append(SetSpec(str(name), str(spec.get("description", "")), cases))
    return sets


def _count(sets: list[SetSpec]) -> int:
    return sum(len(s.cases) for s in sets)


def _config(base: Config, merged: dict, cli: list[tuple], where: str) -> Config:
    """A copy of ``base`` with the case's overrides, then the command line's (``cli`` entries), checked."""
    import copy

    cfg = copy.deepcopy(base)
    entries = [(*_split(key), value, where) for key, value in merged.items()]
    cfg.apply(entries + list(cli))
    try:
        cfg.validate_cross()
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    return cfg


def _split(key: str) -> tuple[str, str]:
    section, _, name = key.rpartition(".")
    return section, name


def cli_entries(items: list[str]) -> list[tuple]:
    """``NODE.PARAM=VALUE`` items (``--set``) as Config entries, values read as YAML (as ``avc sim`` does)."""
    load_config(None, list(items))  # one line naming a malformed item or a bad value
    out = []
    for item in items:
        key, _, raw = item.partition("=")
        out.append((*_split(key), override_value(key, raw), f"--set {item}"))
    return out


def run_case(job: tuple[Config, float]) -> dict:
    """One case in a worker: ``avc sim``'s run and metrics (JSON-safe: NaN and inf become None)."""
    from ..analysis.output import _json_safe
    from .scenarios import run_sim

    cfg, duration = job
    start = time.perf_counter()
    metrics, _, _ = run_sim(cfg, duration)
    return {"metrics": _json_safe(metrics), "wall_time": time.perf_counter() - start}


def _worker_init() -> None:
    """Pool workers: Ctrl-C is the parent's to handle, and a worker ends with its parent, however it ends."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent was already gone
            os._exit(1)


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM raises KeyboardInterrupt in the main thread while the sweep runs, so that it stops its pool."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: s to connect to a Dask scheduler and hear it answer
SCHEDULER_TIMEOUT = 10.0


def _probe_scheduler(address: str, timeout: float) -> None:
    """SweepError unless a Dask scheduler answers at ``address`` within ``timeout`` s: connected, the Dask
    handshake, and ``identity`` answered by a Scheduler. ``Client`` itself waits for ever on a listener that
    accepts and says nothing (an HTTP server)."""
    import asyncio

    from distributed.comm import connect

    async def identity():
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), timeout))
    except (OSError, TimeoutError, ValueError) as e:
        detail = str(e) or f"no Dask answer within {timeout:g} s (a listener that is not a Dask scheduler?)"
        raise SweepError(f"--scheduler {address}: cannot connect to the Dask scheduler: {detail}") from None
    except Exception as e:  # noqa: BLE001 -- a listener that speaks something else: its bytes do not decode
        raise SweepError(f"--scheduler {address}: not a Dask scheduler ({type(e).__name__})") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise SweepError(f"--scheduler {address}: not a Dask scheduler (it answered {str(reply)[:80]!r})")


@contextlib.contextmanager
def executor(scheduler: str | None = None, workers: int | None = None):
    """(executor, description): a process pool of ``workers`` (default: the CPUs), or the Dask cluster at
    ``scheduler``. Raises SweepError if Dask is wanted and missing, or the scheduler cannot be reached."""
    if scheduler is None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # workers inherit it: single-threaded numerics
        n = workers or os.cpu_count() or 1
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads (the progress bar)
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init)
        try:
            with _terminate_as_interrupt():
                yield pool, f"process pool, {n} worker{'s' if n != 1 else ''}"
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)  # the running cases finish (seconds), no new ones
            raise
        else:
            pool.shutdown(wait=True)
        return
    try:
        from distributed import Client
    except ImportError:
        raise SweepError(
            f"--scheduler {scheduler}: needs Dask distributed, which is not installed: pip install 'avc_ros[dask]'"
        ) from None
    if not scheduler.startswith("inproc://"):  # in this process: nothing else can listen there
        _probe_scheduler(scheduler, SCHEDULER_TIMEOUT)
    try:
        client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT}s")
    except (OSError, TimeoutError, ValueError) as e:
        raise SweepError(f"--scheduler {scheduler}: cannot connect to the Dask scheduler: {e}") from None
    try:
        yield client.get_executor(pure=False), f"dask scheduler {scheduler}"
    finally:
        client.close()


def run_sweep(sets: list[SetSpec], pool: Executor, progress=None) -> tuple[dict[str, list[dict]], float]:
    """Run every case of ``sets`` on ``pool``; returns ({set name: [result per case, in the spec's order]},
    wall time in s). A result is {"name", "overrides", "duration", "command", "metrics", "wall_time"} or, for
    a case that raised, {"name", ..., "error"}. ``progress(done, total)`` is called as cases finish."""
    start = time.perf_counter()
    cases = [c for s in sets for c in s.cases]
    futures = {pool.submit(run_case, (c.config, c.duration)): i for i, c in enumerate(cases)}
    results: list[dict | None] = [None] * len(cases)
    if progress is not None:
        progress(0, len(cases))
    for done, fut in enumerate(as_completed(futures), 1):
        i = futures[fut]
        c = cases[i]
        entry = {"name": c.name, "overrides": c.overrides, "duration": c.duration, "command": c.command()}
        try:
            entry.update(fut.result())
        except Exception as e:  # a case that fails is reported, the others go on
            entry["error"] = f"{type(e).__name__}: {e}"
        results[i] = entry
        if progress is not None:
            progress(done, len(cases))
    by_set: dict[str, list[dict]] = {s.name: [] for s in sets}
    for c, r in zip(cases, results, strict=True):
        by_set[c.set].append(r)
    return by_set, time.perf_counter() - start


def _value(metrics: dict, path: tuple[str, ...]):
    v = metrics
    for p in path:
        if not isinstance(v, dict) or p not in v:
            return KeyError
        v = v[p]
    return v


def summarize(results: list[dict]) -> dict:
    """Per row of :data:`SUMMARY` that some case reports: worst, median, the worst case's name, cases counted
    and cases without a value ("never" for a re-convergence time)."""
    out = {}
    runs = [r for r in results if "metrics" in r]
    for path, _label, worse in SUMMARY:
        key = ".".join(path)
        pairs = [(r["name"], _value(r["metrics"], path)) for r in runs]
        pairs = [(n, v) for n, v in pairs if v is not KeyError]
        if not pairs:
            continue
        nums = [(n, v) for n, v in pairs if v is not None]
        missing = len(pairs) - len(nums)
        row = {"worst": None, "median": None, "worst_case": None, "cases": len(pairs), "none": missing}
        if nums:
            name, value = worse(nums, key=lambda nv: nv[1])
            row.update(worst=value, median=statistics.median(v for _, v in nums), worst_case=name)
        if missing and path[0] in NEVER:
            never = next(n for n, v in pairs if v is None)
            row.update(worst=None, worst_case=never)  # a case that never re-converged is the worst
        out[key] = row
    failed = [r["name"] for r in results if "error" in r]
    if failed:
        out["failed"] = failed
    return out


def report(sets: list[SetSpec], by_set: dict[str, list[dict]], meta: dict) -> dict:
    """The JSON document of a sweep: meta (spec, executor, wall time), then per set its summary and cases."""
    return {
        **meta,
        "sets": {
            s.name: {"description": s.description, "summary": summarize(by_set[s.name]), "cases": by_set[s.name]}
            for s in sets
        },
    }


def label_of(key: str) -> str:
    for path, label, _ in SUMMARY:
        if ".".join(path) == key:
            return label
    return key
