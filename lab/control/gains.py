"""The one small interface of this package's controllers: a model, gains as a frozen dataclass.

A controller is built on a model (``model``: the :class:`~lab.params.RobotParams` of a torque
loop, the :class:`~lab.model.arm.ArmModel` of an outer law) and holds its ``gains``, an
instance of its class's ``Gains``: a frozen dataclass whose fields carry their units and are
checked when it is made. ``with_gains(**changes)`` gives the same controller on the same model
with some gains changed: the dashboard's sliders and the lessons retune a running law this way
(the simulation's ``retune``). ``gain_dict()`` is what a run's sidecar records.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import ClassVar

from lab.params import N_JOINTS


def per_joint(gains, name: str) -> None:
    """In a Gains' ``__post_init__``: field ``name`` as three finite floats >= 0 (one number is
    given to every joint); a ValueError names the field otherwise."""
    v = getattr(gains, name)
    try:
        t = (float(v),) * N_JOINTS if isinstance(v, (int, float)) else tuple(float(x) for x in v)
    except (TypeError, ValueError):
        t = ()
    if len(t) != N_JOINTS or not all(math.isfinite(x) and x >= 0 for x in t):
        raise ValueError(f"{type(gains).__name__}.{name} = {v!r}: must be one or {N_JOINTS} finite numbers >= 0")
    object.__setattr__(gains, name, t)


def non_negative(gains, name: str) -> None:
    """In a Gains' ``__post_init__``: field ``name`` as one finite float >= 0."""
    v = getattr(gains, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{type(gains).__name__}.{name} = {v!r}: must be a finite number >= 0")
    object.__setattr__(gains, name, float(v))


class Controller:
    """A controller: ``model``, ``gains`` (a ``Gains``), ``with_gains``, ``gain_dict``; a subclass
    sets ``Gains`` and ``name`` and derives what its ``pack()`` needs in ``__init__``."""

    Gains: ClassVar[type]
    name: ClassVar[str]

    def __init__(self, model, gains=None) -> None:
        gains = self.Gains() if gains is None else gains
        if not isinstance(gains, self.Gains):
            raise TypeError(f"{type(self).__name__} takes {self.Gains.__name__}, not {type(gains).__name__}")
        self.model, self.gains = model, gains

    def with_gains(self, **changes):
        """This controller on the same model with the gains ``changes`` (field names of ``Gains``)."""
        known = [f.name for f in fields(self.gains)]
        unknown = sorted(set(changes) - set(known))
        if unknown:
            raise TypeError(f"{type(self).__name__} has no gain {', '.join(unknown)} (its gains: {', '.join(known)})")
        return type(self)(self.model, replace(self.gains, **changes))

    def gain_dict(self) -> dict:
        """The gains for a run's sidecar (per-joint gains as lists)."""
        out = {}
        for f in fields(self.gains):
            v = getattr(self.gains, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


class ArmLaw(Controller):
    """An outer law on ``model``, the arm the controller knows (``arm``: its rigid body, torque
    capacities and joint limits)."""

    @property
    def arm(self):
        return self.model
