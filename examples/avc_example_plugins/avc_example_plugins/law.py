"""``faded_chapter``: the chapter's certainty-equivalence law (eq. 23) whose feed-forward fades in after each new
estimate, so that the force does not jump when an estimate latches."""

from __future__ import annotations

import math

from avc_ros.core.control import CertaintyEquivalence, LawContext
from avc_ros.core.flatness import FlatnessController
from avc_ros.core.params import Param


class FadedChapterLaw(CertaintyEquivalence):
    """Eq. (23) with f_e, f_e', f_e'' scaled by a C1 ramp s(tau) = 3 tau^2 - 2 tau^3 over ``fade_time`` s from the
    sample at which a new latched estimate appears (s = 1 after that); the derivatives of s are left out, a small
    error over the fade only. ``fade_time: 0`` is the chapter's law exactly."""

    name = "faded_chapter"
    delay_compensated = True  # one measurement per sample, the force acts from the sample on: it may be wrapped
    PARAMS = {"fade_time": Param(0.3, "faded_chapter: time (s) over which a new estimate's feed-forward fades in",
                                 "nonnegative")}  # fmt: skip

    @classmethod
    def from_params(cls, params: dict, context: LawContext):
        c = context
        law = cls(FlatnessController(c.model, zeta=c.zeta, omega_n=c.omega_n, force_limit=c.force_limit,
                                     form=c.form), c.feedforward)  # fmt: skip
        law.fade_time = params["fade_time"]
        return law

    def reset(self) -> None:
        self._estimate, self._since = None, -math.inf

    def force(self, t, state, reference, status, applied) -> float:
        if not hasattr(self, "_since"):
            self.reset()
        latched = status.latched if (self.feedforward and status is not None) else None
        if latched is not self._estimate:
            self._estimate, self._since = latched, t
        tau = 1.0 if self.fade_time <= 0 else min(1.0, max(0.0, (t - self._since) / self.fade_time))
        s = tau * tau * (3.0 - 2.0 * tau)
        f, df, ddf = (0.0, 0.0, 0.0) if latched is None else latched.derivatives(t)
        self.feedforward_used = s * f
        x1, v1, x2, v2 = state
        u = self.controller.force(x1, v1, x2, v2, reference, s * f, s * df, s * ddf)
        self.saturated = self.controller.saturated
        return u
