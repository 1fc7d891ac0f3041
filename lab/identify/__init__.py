"""Valve identification, the paper's Section IV (MODEL.md §6 E1, DIAGNOSIS.md "Valve identification").

Split by concern, as :mod:`lab.diagnosis` is: :mod:`~lab.identify.samples` (flow samples of a run
by (6)), :mod:`~lab.identify.surfaces` (the physically valid surfaces (15)-(16) and (14), fitted),
:mod:`~lab.identify.fit` (:func:`identify`, the API), :mod:`~lab.identify.validation` (held-out
currents), :mod:`~lab.identify.uncertainty` (95 % intervals), :mod:`~lab.identify.figures`,
:mod:`~lab.identify.report` (valve.json and report.html) and :mod:`~lab.identify.command`
(``python -m lab identify-valve``).
"""

from lab.errors import IdentificationError
from lab.identify.command import add_arguments, run
from lab.identify.figures import figure_pngs, validation_png
from lab.identify.fit import Identification, JointFit, PathFit, identify
from lab.identify.report import report_html, write_outputs
from lab.identify.samples import END_BAND, RunSamples, flow_samples
from lab.identify.surfaces import GAMMA_DEFAULT, GAMMA_SEARCH, current_shape

__all__ = [
    "END_BAND",
    "GAMMA_DEFAULT",
    "GAMMA_SEARCH",
    "IdentificationError",
    "Identification",
    "JointFit",
    "PathFit",
    "RunSamples",
    "add_arguments",
    "current_shape",
    "figure_pngs",
    "flow_samples",
    "identify",
    "report_html",
    "run",
    "validation_png",
    "write_outputs",
]
