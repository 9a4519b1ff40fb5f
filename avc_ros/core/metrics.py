"""Figures of merit of a section 6 run, computed from time series (simulation, node graph or recording)."""

from __future__ import annotations

import math

import numpy as np

OMEGA_TIMES = (0.02, 0.05, 0.1, 0.2)  # s after the identifier starts
AMPLITUDE_TIMES = (0.2, 0.3, 0.5)
STEADY_DELAY = 2.0  # the steady window starts this long after T2 (s)


def _at(t: np.ndarray, values: np.ndarray, when: float) -> float | None:
    """The value at the sample nearest ``when``, or None outside the series."""
    if len(t) == 0 or when < t[0] - 1e-9 or when > t[-1] + 1e-9:
        return None
    return float(values[int(np.argmin(np.abs(t - when)))])


def _rel(value: float | None, true: float) -> float | None:
    if value is None or true == 0.0:
        return None
    return abs(value - true) / abs(true)


def oscillation_rms(t: np.ndarray, x: np.ndarray, start: float) -> float | None:
    """RMS of x about its mean over t >= start."""
    sel = t >= start
    if sel.sum() < 2:
        return None
    seg = x[sel]
    return float(np.sqrt(np.mean((seg - seg.mean()) ** 2)))


def identification_metrics(series, omega, amplitude, phase, start_time=0.0) -> dict:
    """Estimates and their errors; ``series`` needs t, omega_e, amplitude_e, phase_e."""
    t = series["t"]
    omega_est = float(series["omega_e"][-1])
    amplitude_est = float(series["amplitude_e"][-1])
    phase_est = float(series["phase_e"][-1])
    phase_err = abs(math.remainder(phase_est - phase, 2.0 * math.pi))
    return {
        "omega_true": omega,
        "omega_est": omega_est,
        "amplitude_true": amplitude,
        "amplitude_est": amplitude_est,
        "phase_true": phase,
        "phase_est": phase_est,
        "phase_abs_err": phase_err,
        "omega_rel_err": {f"{s:g}": _rel(_at(t, series["omega_e"], start_time + s), omega) for s in OMEGA_TIMES},
        "amplitude_rel_err": {
            f"{s:g}": _rel(_at(t, series["amplitude_e"], start_time + s), amplitude) for s in AMPLITUDE_TIMES
        },
    }


CHANGE_STEADY_DELAY = 8.0  # after a change of the disturbance the steady window starts this much later (s)
TRUTH_OMEGA_TIMES = (("0.3", 0.3), ("1.0", 1.0), ("2.0", 2.0), ("5.0", 5.0))
TRUTH_AMPLITUDE_TIMES = (("1.0", 1.0),)


def steady_start(reference_end: float, change_time: float | None = None) -> float:
    """Start (s) of the steady window: STEADY_DELAY after T2, and CHANGE_STEADY_DELAY after a change."""
    start = reference_end + STEADY_DELAY
    if change_time is not None:
        start = max(start, change_time + CHANGE_STEADY_DELAY)
    return start


def tracking_metrics(series, reference_end: float, x1_uncontrolled=None, change_time: float | None = None) -> dict:
    """Steady tracking error, attenuation against an uncontrolled run, and force use (x1 as measured)."""
    t = series["t"]
    start = steady_start(reference_end, change_time)
    sel = t >= start
    err = series["x1"] - series["reference"]
    out = {
        "tracking_err_max_steady": float(np.max(np.abs(err[sel]))) if sel.any() else None,
        "tracking_err_rms_steady": float(np.sqrt(np.mean(err[sel] ** 2))) if sel.any() else None,
        "u_max_abs": float(np.max(np.abs(series["u"]))),
        "steady_window_start": start,
    }
    controlled = oscillation_rms(t, series["x1"], start)
    out["x1_oscillation_rms_controlled"] = controlled
    if x1_uncontrolled is not None:
        uncontrolled = oscillation_rms(t, x1_uncontrolled, start)
        out["x1_oscillation_rms_uncontrolled"] = uncontrolled
        if controlled and uncontrolled:
            out["attenuation_db"] = 20.0 * math.log10(uncontrolled / controlled)
        else:
            out["attenuation_db"] = None
    return out


def _settle_time(t: np.ndarray, err: np.ndarray, after: float, bound: float) -> float | None:
    """Time (s) after ``after`` from which |err| stays below ``bound`` to the end; None if it never does."""
    sel = t >= after
    tt, ee = t[sel], np.abs(err[sel])
    if len(tt) == 0 or ee[-1] >= bound:
        return None
    above = np.nonzero(ee >= bound)[0]
    if len(above) == 0:
        return 0.0
    return float(tt[min(above[-1] + 1, len(tt) - 1)] - after)


def truth_metrics(
    series, reference_end: float, disturbance, x1_true_uncontrolled=None, start_time: float = 0.0
) -> dict:
    """Metrics from the true x1 and against the true disturbance at each time (issue 11's contract).

    ``series`` needs t, reference, omega_e, amplitude_e and, where the true x1 is known, x1_true (without it
    the keys of the true x1 are None); ``disturbance`` provides ``true_omega(t)``, ``true_amplitude(t)`` and
    ``change_time``. Returns the *_true tracking keys, attenuation_db_true, omega_rel_err / amplitude_rel_err
    entries ("0.3", "1.0", "2.0", "5.0", "end" / "1.0", "end"), and with a change reconverge_time_50um and
    reconverge_time_10um (s after the change).
    """
    t = series["t"]
    change = getattr(disturbance, "change_time", None)
    start = steady_start(reference_end, change)
    sel = t >= start
    known = "x1_true" in series  # a recording of a real plant has no true x1: those keys are None
    err = series["x1_true"] - series["reference"] if known else None
    out: dict = {
        "tracking_err_max_steady_true": float(np.max(np.abs(err[sel]))) if known and sel.any() else None,
        "tracking_err_rms_steady_true": float(np.sqrt(np.mean(err[sel] ** 2))) if known and sel.any() else None,
    }
    if not known:
        out["attenuation_db_true"] = None
    elif x1_true_uncontrolled is not None:
        controlled = oscillation_rms(t, series["x1_true"], start)
        uncontrolled = oscillation_rms(t, x1_true_uncontrolled, start)
        out["x1_oscillation_rms_controlled_true"] = controlled
        out["attenuation_db_true"] = (
            20.0 * math.log10(uncontrolled / controlled) if controlled and uncontrolled else None
        )
    omega, amp = {}, {}
    for key, s in TRUTH_OMEGA_TIMES:
        when = start_time + s
        omega[key] = _rel(_at(t, series["omega_e"], when), disturbance.true_omega(when))
    omega["end"] = _rel(float(series["omega_e"][-1]), disturbance.true_omega(float(t[-1])))
    for key, s in TRUTH_AMPLITUDE_TIMES:
        when = start_time + s
        amp[key] = _rel(_at(t, series["amplitude_e"], when), disturbance.true_amplitude(when))
    amp["end"] = _rel(float(series["amplitude_e"][-1]), disturbance.true_amplitude(float(t[-1])))
    out["omega_rel_err"] = omega
    out["amplitude_rel_err"] = amp
    if change is not None:
        out["reconverge_time_50um"] = _settle_time(t, err, change, 50e-6) if known else None
        out["reconverge_time_10um"] = _settle_time(t, err, change, 10e-6) if known else None
    return out


def merge_metrics(base: dict, extra: dict) -> dict:
    """``base`` updated with ``extra``; nested dicts (omega_rel_err, amplitude_rel_err) gain entries."""
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k].update(v)
        else:
            base[k] = v
    return base
