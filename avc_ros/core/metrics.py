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


def tracking_metrics(series, reference_end: float, x1_uncontrolled=None) -> dict:
    """Steady tracking error, attenuation against an uncontrolled run, and force use."""
    t = series["t"]
    start = reference_end + STEADY_DELAY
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
