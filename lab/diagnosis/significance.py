"""Is a candidate's held-out improvement beyond what noise and its free parameters would give?

For a candidate whose errors on the held-out part are e_c = e_0 - d (e_0 the nominal model's,
d the change of the prediction it makes, fixed by a fit on *other* data), the improvement is

    D = sum(e_0^2 - e_c^2) = 2 <e_0, d> - <d, d>.

If the nominal model were right, e_0 would be the transducers' noise n alone, and D would be
Gaussian with mean -<d, d> (a fitted correction can only hurt on fresh noise: that is the
price of its free parameters) and variance 4 Var(<n, d>). The noise enters the errors through
known linear filters (the Savitzky-Golay estimates at the ends of each window, propagated
through the simulator; the smoothed torques), so Var(<n, d>) is computed exactly from the
estimated noise levels (:meth:`lab.diagnosis.bundle.Bundle.chamber_noise_var`). The test
statistic is

    z = D / (2 sqrt(Var(<n, d>)))

and a candidate is significant on a joint when z >= :data:`Z_CRIT` (one-sided p < 3e-5 per
test, which keeps the family-wise false-alarm rate of the ~25 joint-candidate tests of one
diagnosis under 1e-3), *and* the improvement is of practical size: it shrinks that joint's
own gap by at least :data:`MIN_JOINT_SHRINK` and removes at least :data:`MIN_NOISE_FRACTION`
of the noise power of the data it was tested on. A candidate is then *significant* (in
diagnosis.json) when it passes that test and shrinks the total gap by at least
:data:`MIN_SHRINK` (so a detectable but negligible improvement, say a shrink of 0.01, is
not called significant). In forward selection an addition is kept while its own held-out
test passes against the model chosen so far: its share of the *total* gap can be small when
the effects already chosen leave a larger remainder on other joints or levels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Z_CRIT = 4.0
MIN_JOINT_SHRINK = 0.2
MIN_NOISE_FRACTION = 0.02
MIN_SHRINK = 0.03  #: least share of the total gap a significant candidate removes


@dataclass(frozen=True)
class HeldOutTest:
    """The held-out test of one candidate on one joint (or on the whole arm)."""

    improvement: float  #: D, scaled by the level's scale squared
    noise_sd: float  #: 2 sqrt(Var <n, d>), same units
    noise_power: float  #: expected sum of the noise's squares in the tested data, same units
    gap_before: float | None  #: the joint's (or level's) own gap before
    gap_after: float | None  #: and after

    @property
    def z(self) -> float:
        if self.noise_sd <= 0.0:
            return math.inf if self.improvement > 0.0 else 0.0
        return self.improvement / self.noise_sd

    @property
    def shrink(self) -> float:
        if not self.gap_before:
            return 0.0
        return 1.0 - (self.gap_after or 0.0) / self.gap_before

    @property
    def significant(self) -> bool:
        return self.z >= Z_CRIT and self.shrink >= MIN_JOINT_SHRINK and self.improvement >= MIN_NOISE_FRACTION * self.noise_power

    def p_value(self) -> float:
        """One-sided p of z under the Gaussian null."""
        return 0.5 * math.erfc(self.z / math.sqrt(2.0)) if math.isfinite(self.z) else 0.0
