"""Session set-up: compile the simulation core once before any test runs.

numba compiles the core on first use and caches it beside the sources (lab/jit.py). Doing it
here, in the test process, means the command-line tests' subprocesses read the cache instead
of each compiling under their timeouts on a fresh clone.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def compiled_core():
    from lab.sim import experiments as ex
    from lab.sim import motion_experiments as mx

    ex.run_torque_sine(ex.TorqueSineSettings(duration_s=0.01), ex.PLANTS["bench"])
    mx.run_trajectory(mx.TrajectorySettings(duration_s=0.01, outer="computed_torque"), ex.PLANTS["bench"])
    mx.run_trajectory(mx.TrajectorySettings(duration_s=0.01), ex.PLANTS["ideal"])
    mx.run_hybrid_force(mx.HybridSettings(duration_s=0.01), ex.PLANTS["bench"])
