"""The state of the two carts, in one order everywhere: z1..z4 of eq. (9).

:class:`CartState` is what the sensor model measures, what a driver's sample
carries and what the state message codec reads and writes (by field name: the
message keeps positions and velocities in separate arrays).
"""

from __future__ import annotations

from typing import NamedTuple


class CartState(NamedTuple):
    """Positions (m) and velocities (m/s) of the primary (1) and absorber (2) carts: z1, z2, z3, z4 of eq. (9).

    A velocity is None where the hardware measures positions only and nothing estimated it.
    """

    x1: float
    v1: float | None
    x2: float
    v2: float | None

    def with_velocities(self, default: float = 0.0) -> CartState:
        """The same state with a missing velocity replaced by ``default``."""
        return CartState(
            self.x1, default if self.v1 is None else self.v1, self.x2, default if self.v2 is None else self.v2
        )
