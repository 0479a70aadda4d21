"""Physical constants (SI, CODATA 2018 exact values where defined); one home for all."""

from __future__ import annotations

import math

#: Boltzmann constant, J/K.
BOLTZMANN = 1.380649e-23
#: Vacuum permeability, T·m/A (the pre-2019 exact value; the difference is < 1e-9).
MU0 = 4e-7 * math.pi
#: Default temperature of the experiments, K.
ROOM_TEMPERATURE = 295.0

__all__ = ["BOLTZMANN", "MU0", "ROOM_TEMPERATURE"]
