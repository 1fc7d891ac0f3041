"""Open-loop commands: a constant current held on one valve (the paper's E1 valve tests)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.params import N_JOINTS


@dataclass(frozen=True)
class ConstantCurrent:
    """Holds ``current_ma`` [mA] on ``joint`` (1..3) and 0 mA on the other valves."""

    joint: int
    current_ma: float

    name = "constant_current"

    def gain_dict(self) -> dict:
        return {"current_ma": self.current_ma}

    def currents_ma(self) -> list[float]:
        return [self.current_ma if j + 1 == self.joint else 0.0 for j in range(N_JOINTS)]

    def pack(self) -> np.ndarray:
        return np.array(self.currents_ma())
