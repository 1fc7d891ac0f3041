"""95 % intervals of the real-data fits from their Jacobians, with residuals that are not independent.

A fit to a smooth measured signal leaves a smooth residual: neighbouring samples share their error,
so ``s^2 (J^T J)^-1`` alone would make intervals as if every sample were news. The covariance is
inflated by the AR(1) factor of the residual (:func:`residual_inflation`).
"""

from __future__ import annotations

import numpy as np

Z95 = 1.959964  #: two-sided 95 % point of the normal distribution


def residual_inflation(residual: np.ndarray, n_params: int) -> float:
    """(1 + rho) / (1 - rho) of the residual's lag-1 autocorrelation rho: how many neighbouring samples
    share one error (AR(1)); at least 1, at most n / n_params."""
    r = residual - residual.mean()
    den = float(r @ r)
    rho = float(r[1:] @ r[:-1]) / den if den > 0 else 0.0
    rho = min(max(rho, 0.0), 1.0 - 1e-9)
    return float(min(max((1.0 + rho) / (1.0 - rho), 1.0), len(r) / max(n_params, 1)))
