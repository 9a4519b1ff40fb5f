"""The offline closed loop with a canceller in the controller's feed-forward slot (issue 16 comparison).

It is :func:`avc_ros.core.simulation.simulate_closed_loop` itself, with the control law
:class:`CancellerLaw`: the flatness law of eq. (23) whose feed-forward comes from a
:class:`~avc_ros.evaluation.cancellers.Canceller`, which is then updated with the
sample (positions only, velocities None), the force applied over the previous sample and
the measured tracking error e = x1 - L*. The flatness law gets the sensor's velocities
(differenced, on an ECP).
"""

from __future__ import annotations

import numpy as np

from ..core.control import ControlLaw
from ..core.flatness import FlatnessController
from ..core.simulation import simulate_closed_loop
from ..core.state import CartState
from ..core.trajectory import BezierTrajectory
from .cancellers import Canceller


class CancellerLaw(ControlLaw):
    """u from the flatness law with the canceller's f, f', f''; then the canceller takes the sample."""

    def __init__(self, controller: FlatnessController, canceller: Canceller | None):
        self.controller, self.canceller = controller, canceller

    def force(self, t, state, reference, status, applied) -> float:
        c = self.canceller
        ff = c.feedforward(t) if c is not None else (0.0, 0.0, 0.0)
        self.feedforward_used = ff[0]
        u = self.controller.force(state.x1, state.v1, state.x2, state.v2, reference, *ff)
        if c is not None:
            c.update(t, CartState(state.x1, None, state.x2, None), applied, state.x1 - reference[0])
        return u


def simulate_with_canceller(
    plant,
    sensor,
    canceller: Canceller | None,
    controller: FlatnessController | None,
    trajectory: BezierTrajectory,
    sample_period: float,
    duration: float,
) -> dict[str, np.ndarray]:
    """Series t, x1_true, x1, reference, u, f, f_e and cost_us (controller and canceller work per sample)."""
    law = CancellerLaw(controller, canceller) if controller is not None else None
    result = simulate_closed_loop(plant, sensor, None, law, trajectory, sample_period, duration, record_cost=True)
    s = result.series
    out = {k: s[k] for k in ("t", "x1_true", "x1", "u", "f", "f_e")}
    out["reference"] = s["reference"]
    out["cost_us"] = result.meta["cost"] * 1e6
    return out
