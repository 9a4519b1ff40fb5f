"""``offset_sim``: the simulated plant whose position sensors read a constant offset, as an incremental encoder
zeroed with the cart off its spring's rest position does."""

from __future__ import annotations

import dataclasses

from avc_ros.core.params import Param
from avc_ros.drivers.sim import SimDriver


class OffsetSimDriver(SimDriver):
    """:class:`~avc_ros.drivers.sim.SimDriver` with ``offset_x1`` and ``offset_x2`` (m) added to every measured
    position. Only the measurement changes (``measure()``, the one hook of the simulated plant's sensing): the carts,
    the safety limits and the force are the plain simulation's."""

    name = "offset_sim"
    PARAMS = {
        **SimDriver.PARAMS,
        "offset_x1": Param(0.0, "offset_sim driver: constant error of the measured x1 (m)"),
        "offset_x2": Param(0.0, "offset_sim driver: constant error of the measured x2 (m)"),
    }

    def on_configure(self, params: dict) -> None:
        super().on_configure(params)  # sets sample_period; synchronous is the class's (True)
        self.offsets = (params["offset_x1"], params["offset_x2"])

    def measure(self):
        sample = super().measure()
        state = sample.state._replace(x1=sample.state.x1 + self.offsets[0], x2=sample.state.x2 + self.offsets[1])
        return dataclasses.replace(sample, state=state)
