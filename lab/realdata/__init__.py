"""Real data: the lab's friction and leakage laws on cylinders measured by other people.

``shared/data/evazillen/`` (CC0, SOURCE.md there) holds seal friction runs at 1-7 bar and closed
chambers losing pressure, from single-acting 3D-printed cylinders. This package reads them
(:mod:`~lab.realdata.readers`), fits the plant's own laws to them (:mod:`~lab.realdata.friction_fit`
with :func:`lab.sim.effects.friction.stribeck_friction`, :mod:`~lab.realdata.leakage_fit` with
:func:`lab.sim.effects.leakage.leak_mass_flow_kg_s`), tests them on held-out data, and reports
(:mod:`~lab.realdata.report`). :func:`add_arguments` / :func:`run` are ``python -m lab real-data``.
"""

from lab.realdata.command import add_arguments, run
from lab.realdata.readers import RealDataError

__all__ = ["RealDataError", "add_arguments", "run"]
