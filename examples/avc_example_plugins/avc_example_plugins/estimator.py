"""``banded_algebraic``: the chapter's algebraic identifier (section 4), whose latched estimate is passed on only
when its frequency lies in the band the user knows (a motor's speed range, say)."""

from __future__ import annotations

from avc_ros.core.estimator import Estimator
from avc_ros.core.harmonic import AlgebraicEstimator
from avc_ros.core.params import ConfigError, Param


class BandedAlgebraicEstimator(AlgebraicEstimator):
    """:class:`~avc_ros.core.harmonic.AlgebraicEstimator` (every parameter of the chapter's identifier), plus
    ``band_low`` and ``band_high`` (rad/s): a latched estimate outside the band is withheld (no feed-forward) and
    identification restarts, so that a latch on noise or a transient never reaches the controller."""

    name = "banded_algebraic"
    PARAMS = {
        **AlgebraicEstimator.PARAMS,
        "band_low": Param(5.0, "banded_algebraic: lowest plausible disturbance frequency (rad/s)", "positive"),
        "band_high": Param(30.0, "banded_algebraic: highest plausible disturbance frequency (rad/s)", "positive"),
    }

    @classmethod
    def validate(cls, params: dict, context) -> None:
        super().validate(params, context)
        if not params["band_high"] > params["band_low"]:
            raise ConfigError(f"band_high = {params['band_high']!r}: must exceed band_low = {params['band_low']!r}")

    def __init__(self, model, sample_period: float, params: dict):
        super().__init__(model, sample_period, params)
        self.band = (params["band_low"], params["band_high"])
        self.withheld = 0
        self._judged = None  # the newest latched estimate judged against the band
        self._passed = None  # the newest one inside it: what the controller is given

    def update(self, t, state, applied=None) -> None:
        super().update(t, state, applied)
        latched = self.identifier.estimate
        if latched is not None and latched is not self._judged:
            self._judged = latched
            if self.band[0] <= latched.omega <= self.band[1]:
                self._passed = latched
            else:  # withheld, and identified afresh
                self.withheld += 1
                self.identifier.restart()

    def status(self):
        return super().status()._replace(latched=self._passed)

    # the feed-forward of the estimate passed on (the base class's, from status()), not the identifier's own
    feedforward = Estimator.feedforward

    @property
    def counters(self) -> dict[str, int]:
        return {**super().counters, "withheld": self.withheld}
