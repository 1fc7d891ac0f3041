"""Sim-to-real diagnosis (DIAGNOSIS.md): where the gap lies, which effect, how far it shrinks.

API: ``diagnose(run_paths, out_dir=None, progress=None) -> dict`` returns the diagnosis.json
document (and writes DIR/diagnosis.json and DIR/report.html when ``out_dir`` is given);
``progress`` receives one-line messages. A run that breaks LOG_FORMAT.md or contradicts its
sidecar raises :class:`DiagnosisInputError` (a :class:`lab.errors.LogFormatError`) naming
the file. :mod:`lab.diagnosis.command` is the command: ``add_arguments(parser)`` and
``run(args) -> int``.

Modules, in the order the data flows: ``data`` (reading and checks), ``flows`` (the valve
law on arrays), ``chamber`` and ``rigid`` (each level's prediction from measured signals),
``bundle`` (the runs together, the metric, the noise algebra), ``candidates`` (the fitting
tools; each effect's candidate is in its own file, lab/sim/effects/), ``significance`` (the held-out test),
``where`` (band and condition), ``core`` (``diagnose``), ``report``, ``command``.
"""

from lab.diagnosis.core import FORMAT, diagnose
from lab.diagnosis.data import DiagnosisInputError

__all__ = ["FORMAT", "DiagnosisInputError", "diagnose"]
