"""Unmodelled effects plugged into the plant through one small interface (see ``base``).

Every effect name of DIAGNOSIS.md is here, one file each, with physical parameters, per joint,
composable; each registers itself in :data:`EFFECTS` (imported below in the registry's order,
which is the mystery plant's). ``make_effect(name, params, **fields)`` builds one,
``parse_effect("friction:joints=2,coulomb_nm=1.5")`` reads the command line's form (lists as ``1+3``).
"""

from __future__ import annotations

import importlib
import math
import pkgutil
from dataclasses import fields

from lab.params import RobotParams

# the registry's order (the mystery plant draws in it): keep these imports in this order
# isort: off
from lab.sim.effects.base import EFFECTS, CompiledEffect, Diagnosis, Effect, Signals, check_joints, overrides, per_joint, register
from lab.sim.effects.friction import Friction, stribeck_friction
from lab.sim.effects.valve_dynamics import ValveDynamics
from lab.sim.effects.flow_saturation import FlowSaturation
from lab.sim.effects.supply_pressure_drop import SupplyPressureDrop
from lab.sim.effects.heat_transfer import HeatTransfer
from lab.sim.effects.leakage import LEAK_LAWS, Leakage, leak_mass_flow_kg_s
from lab.sim.effects.delay import Delay
from lab.sim.effects.payload import Payload

# isort: on


def _discover() -> None:
    """Import every other module of this package: an effect's file dropped here registers
    itself (after the lab's own, in the order of the files' names). Such a file imports
    lab.sim.signals and lab.sim.effects.base, never lab.sim.kernel (which imports this package)."""
    for module in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        importlib.import_module(f"{__name__}.{module.name}")


_discover()


def effect_fields(name: str) -> list[str]:
    return [f.name for f in fields(EFFECTS[name]) if not f.name.startswith("_")]


def make_effect(name: str, params: RobotParams, **values) -> Effect:
    """An effect by its DIAGNOSIS.md name; friction without joint-level values takes MODEL.md
    §7.1's piston law, valve dynamics the datasheet's spool."""
    if name not in EFFECTS:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    known = effect_fields(name)
    bad = [k for k in values if k not in known]
    if bad:
        raise ValueError(f"effect {name}: unknown parameter {bad[0]!r}; parameters: {', '.join(known)}")
    if name == "friction" and not set(values) - {"joints"}:
        return Friction.from_piston(params, joints=tuple(values.get("joints", (1, 2, 3))))
    if name == "valve_dynamics":
        values = {"natural_hz": params.spool.natural_hz, "damping": params.spool.damping, **values}
    return EFFECTS[name](**values)


def _value(text: str):
    if "+" in text:
        return tuple(_value(t) for t in text.split("+"))
    try:
        v = int(text)
    except ValueError:
        try:
            v = float(text)
        except ValueError:
            return text
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"{text!r} is not a finite number")
    return v


def parse_effect(spec: str, params: RobotParams) -> Effect:
    """``NAME[:key=value,key=value]``, lists joined by ``+`` (``joints=1+3``); ValueError names the part."""
    name, _, rest = spec.partition(":")
    values = {}
    for part in filter(None, rest.split(",")):
        key, eq, text = part.partition("=")
        if not eq or not key:
            raise ValueError(f"--effect {spec}: expected key=value, got {part!r}")
        values[key.strip()] = _value(text.strip())
    if "joints" in values and not isinstance(values["joints"], tuple):
        values["joints"] = (values["joints"],)
    try:
        return make_effect(name.strip(), params, **values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--effect {spec}: {e}") from None


__all__ = [
    "Effect",
    "CompiledEffect",
    "Diagnosis",
    "register",
    "Signals",
    "overrides",
    "per_joint",
    "check_joints",
    "EFFECTS",
    "LEAK_LAWS",
    "leak_mass_flow_kg_s",
    "make_effect",
    "parse_effect",
    "Friction",
    "stribeck_friction",
    "ValveDynamics",
    "FlowSaturation",
    "Delay",
    "SupplyPressureDrop",
    "HeatTransfer",
    "Leakage",
    "Payload",
]
