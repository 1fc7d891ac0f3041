"""Sim-to-real diagnosis (DIAGNOSIS.md): where the gap lies, which effect, how far it shrinks.

``diagnose(run_paths, out_dir=None, progress=None) -> dict`` is the API (the diagnosis.json
document); :mod:`lab.diagnosis.command` is the ``python -m lab diagnose`` command.
"""

from lab.diagnosis.core import FORMAT, diagnose
from lab.diagnosis.data import DiagnosisInputError

__all__ = ["FORMAT", "DiagnosisInputError", "diagnose"]
