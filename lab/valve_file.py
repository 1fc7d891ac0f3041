"""Reader and writer of identified valve surfaces, ``valve.json`` (``pneumatic-valve/1``).

The format is DIAGNOSIS.md's "Valve identification" section::

    {"format": "pneumatic-valve/1",
     "joints": {"1": {"a": {"fill": {"poly_w": [c0, c1, c2]}, "exhaust": {"poly_w": [...]}},
                      "b": {...}, "gamma": 0.15, "orifice_area_m2_per_ma": 3.0e-7}}}

``poly_w`` gives ``u = h(s) (c0 + c1 p + c2 p^2)`` [W] at the nominal supply, ``h(s) = (1+gamma) s
- gamma s^2`` (the ``fill_a_w`` ... of :class:`lab.params.ValveParams`). A joint, chamber or
path without runs is left out; :func:`read_valve_file` keeps the base parameters' surfaces there.

Decisions on points the page leaves open (each enforced below):

- Keys are checked strictly: an unknown key anywhere (``"exhuast"``, ``"joint1"``) is an error,
  since a typo would otherwise silently keep the datasheet's surface.
- Joints are the strings ``"1"``, ``"2"``, ``"3"``; ``gamma`` and ``orifice_area_m2_per_ma`` are
  optional per joint; ``gamma`` must lie in (-1, 1) (exactly where h is monotone on [0, 1]) and
  the area be > 0.
- A path must give a positive flow where its test starts (a fill at P_atm, an exhaust at the
  nominal supply), otherwise the controller's back-solve (MODEL.md §4.4) has no authority, and
  no more than :data:`END_FLOW_TOL` of that where no air can flow (a fill at the supply, an
  exhaust at atmosphere), otherwise the plant pushes a chamber past the supply or below
  atmosphere; :func:`read_valve_file` checks both against the base parameters' pressures.
- Two optional top-level entries carry what ``identify-valve`` measured, for readers, not for
  the plant: ``validation`` (held-out misfits) and ``uncertainty`` (95 % intervals); each must be
  an object and is kept as it is.
- Duplicate JSON keys, ``NaN`` and ``Infinity`` are rejected, as in LOG_FORMAT.md's sidecars.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from lab.errors import ParameterError
from lab.params import N_JOINTS, Poly, RobotParams
from lab.report_files import reject_constant, unique_keys, write_text_atomic

FORMAT = "pneumatic-valve/1"
CHAMBERS = ("a", "b")
DIRECTIONS = ("fill", "exhaust")
#: ValveParams field of each (chamber, direction) path.
VALVE_FIELDS = {
    ("a", "fill"): "fill_a_w",
    ("a", "exhaust"): "exhaust_a_w",
    ("b", "fill"): "fill_b_w",
    ("b", "exhaust"): "exhaust_b_w",
}
JOINT_KEYS = (*CHAMBERS, "gamma", "orifice_area_m2_per_ma")
EXTRA_KEYS = ("validation", "uncertainty")  #: optional top-level objects, kept as they are
END_FLOW_TOL = 0.005  #: flow allowed where none can flow, as a share of the flow where the path starts [-]
GAMMA_RANGE = (-1.0, 1.0)  #: open interval of gamma where h(s) is monotone on [0, 1]

#: A joint's entry once checked: paths (chamber, direction) -> poly_w, gamma, area (None: absent).
JointEntry = dict[str, Any]


def _is_number(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, numbers.Real) and math.isfinite(x)


def _object(x: Any, key: str, where: str, allowed: tuple[str, ...]) -> Mapping:
    if not isinstance(x, Mapping):
        raise ParameterError(f"{where}: key '{key}' must be an object, got {x!r}")
    unknown = [k for k in x if k not in allowed]
    if unknown:
        raise ParameterError(f"{where}: key '{key}.{unknown[0]}' is unknown; expected one of {list(allowed)}")
    return x


def check_valve_data(doc: Any, where: str) -> dict[int, JointEntry]:
    """Check a parsed valve.json document; return ``{joint: entry}`` with floats throughout.

    Each entry has ``"paths"`` (``{(chamber, direction): (c0, c1, c2)}``), ``"gamma"`` and
    ``"orifice_area_m2_per_ma"`` (None where absent). Errors name ``where`` and the key.
    """
    if not isinstance(doc, Mapping):
        raise ParameterError(f"{where}: a valve file must be a JSON object, not {type(doc).__name__}")
    if "format" not in doc:
        raise ParameterError(f"{where}: missing key 'format' (expected {FORMAT!r})")
    if doc["format"] != FORMAT:
        raise ParameterError(f"{where}: key 'format' is {doc['format']!r}, expected {FORMAT!r}")
    unknown = [k for k in doc if k not in ("format", "joints", *EXTRA_KEYS)]
    if unknown:
        raise ParameterError(
            f"{where}: key '{unknown[0]}' is unknown; expected 'format', 'joints' and optionally {' and '.join(EXTRA_KEYS)}"
        )
    for k in EXTRA_KEYS:
        if k in doc and not isinstance(doc[k], Mapping):
            raise ParameterError(f"{where}: key '{k}' must be an object, got {doc[k]!r}")
    if "joints" not in doc:
        raise ParameterError(f"{where}: missing key 'joints'")
    joints = doc["joints"]
    if not isinstance(joints, Mapping):
        raise ParameterError(f"{where}: key 'joints' must be an object of joints '1'..'3', got {joints!r}")
    out: dict[int, JointEntry] = {}
    for name, entry in joints.items():
        if name not in tuple(str(j) for j in range(1, N_JOINTS + 1)):
            raise ParameterError(f"{where}: key 'joints.{name}' is not a joint: expected '1', '2' or '3'")
        base = f"joints.{name}"
        entry = _object(entry, base, where, JOINT_KEYS)
        paths: dict[tuple[str, str], Poly] = {}
        for ch in CHAMBERS:
            if ch not in entry:
                continue
            chamber = _object(entry[ch], f"{base}.{ch}", where, DIRECTIONS)
            for d in DIRECTIONS:
                if d not in chamber:
                    continue
                key = f"{base}.{ch}.{d}"
                path = _object(chamber[d], key, where, ("poly_w",))
                poly = path.get("poly_w")
                if not (isinstance(poly, list) and len(poly) == 3 and all(map(_is_number, poly))):
                    raise ParameterError(
                        f"{where}: key '{key}.poly_w' must be a list of 3 finite numbers [c0, c1, c2], got {poly!r}"
                    )
                paths[(ch, d)] = (float(poly[0]), float(poly[1]), float(poly[2]))
        gamma = entry.get("gamma")
        if "gamma" in entry and not (_is_number(gamma) and GAMMA_RANGE[0] < gamma < GAMMA_RANGE[1]):
            raise ParameterError(f"{where}: key '{base}.gamma' must be a number in (-1, 1), got {gamma!r}")
        area = entry.get("orifice_area_m2_per_ma")
        if "orifice_area_m2_per_ma" in entry and not (_is_number(area) and area > 0.0):
            raise ParameterError(
                f"{where}: key '{base}.orifice_area_m2_per_ma' must be a positive number of m^2/mA, got {area!r}"
            )
        out[int(name)] = {
            "paths": paths,
            "gamma": None if gamma is None else float(gamma),
            "orifice_area_m2_per_ma": None if area is None else float(area),
        }
    return dict(sorted(out.items()))


def load_valve_file(path: str | Path) -> dict[int, JointEntry]:
    """Read and check ``path``; see :func:`check_valve_data` for what it returns."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParameterError(f"{path}: valve file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ParameterError(f"{path}: cannot read: {e}") from None
    try:
        doc = json.loads(text, object_pairs_hook=unique_keys, parse_constant=reject_constant)
    except json.JSONDecodeError as e:
        raise ParameterError(f"{path}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except ValueError as e:
        raise ParameterError(f"{path}: invalid JSON: {e}") from None
    return check_valve_data(doc, str(path))


def apply_valve_data(base: RobotParams, data: Mapping[int, JointEntry], where: str = "valve data") -> RobotParams:
    """``base`` with each joint's surfaces (and gamma) replaced path by path by ``data``."""
    valves = list(base.valves)
    for joint, entry in data.items():
        v = valves[joint - 1]
        changes: dict[str, Any] = {}
        for (ch, d), poly in entry["paths"].items():
            p_start, p_end = (v.p_atm_pa, v.p_supply_nominal_pa) if d == "fill" else (v.p_supply_nominal_pa, v.p_atm_pa)
            u = poly[0] + (poly[1] + poly[2] * p_start) * p_start
            if not u > 0.0:
                raise ParameterError(
                    f"{where}: key 'joints.{joint}.{ch}.{d}.poly_w' gives {u:.4g} W at {p_start:.0f} Pa, where a "
                    f"{d} starts: the flow there must be positive"
                )
            u_end = poly[0] + (poly[1] + poly[2] * p_end) * p_end
            if u_end > END_FLOW_TOL * u:
                beyond = "past the supply" if d == "fill" else "below atmosphere"
                raise ParameterError(
                    f"{where}: key 'joints.{joint}.{ch}.{d}.poly_w' gives {u_end:.4g} W at {p_end:.0f} Pa, where no air "
                    f"can {d}: it would push a chamber {beyond} (at most {END_FLOW_TOL:.1%} of the {u:.4g} W where it starts)"
                )
            changes[VALVE_FIELDS[(ch, d)]] = poly
        if entry.get("gamma") is not None:
            changes["gamma"] = entry["gamma"]
        valves[joint - 1] = replace(v, **changes)
    return replace(base, valves=tuple(valves))


def read_valve_file(path: str | Path, base: RobotParams) -> RobotParams:
    """The parameters ``base`` with the surfaces of ``path`` loaded in place of the datasheet's.

    Joints and paths the file leaves out keep ``base``'s surfaces; ``gamma`` is replaced where
    given. Raises :class:`~lab.errors.ParameterError` naming the file and the key.
    """
    return apply_valve_data(base, load_valve_file(path), str(path))


def valve_document(data: Mapping[int, JointEntry], extras: Mapping | None = None) -> dict:
    """The ``pneumatic-valve/1`` JSON object of checked ``{joint: entry}`` data (and the :data:`EXTRA_KEYS` of ``extras``)."""
    joints: dict[str, dict] = {}
    for joint, entry in sorted(data.items()):
        out: dict[str, Any] = {}
        for ch in CHAMBERS:
            paths = {d: {"poly_w": [float(c) for c in entry["paths"][(ch, d)]]} for d in DIRECTIONS if (ch, d) in entry["paths"]}
            if paths:
                out[ch] = paths
        if entry.get("gamma") is not None:
            out["gamma"] = float(entry["gamma"])
        if entry.get("orifice_area_m2_per_ma") is not None:
            out["orifice_area_m2_per_ma"] = float(entry["orifice_area_m2_per_ma"])
        joints[str(joint)] = out
    doc: dict[str, Any] = {"format": FORMAT, "joints": joints}
    for k in EXTRA_KEYS:
        if extras is not None and k in extras:
            doc[k] = extras[k]
    return doc


def valve_file_text(data: Mapping, where: str) -> str:
    """The text of a valve.json for the document ``data``, checked first (errors name ``where`` and the key)."""
    checked = check_valve_data(data, where)
    try:
        return json.dumps(valve_document(checked, data), indent=2, allow_nan=False, default=_plain) + "\n"
    except ValueError as e:
        raise ParameterError(f"{where}: {e}") from None


def _plain(x: Any) -> Any:
    if isinstance(x, numbers.Real):
        return float(x)
    raise TypeError(f"not JSON: {type(x).__name__}")


def write_valve_file(path: str | Path, data: Mapping) -> None:
    """Write ``data`` (a ``pneumatic-valve/1`` document) to ``path`` atomically.

    The document is checked with the reader's code first (errors name ``path`` and the key and
    nothing is written), then written to a temporary file beside ``path`` and moved into place.
    """
    path = Path(path)
    where = f"{path} (not written)"
    text = valve_file_text(data, where)
    if not path.parent.is_dir():
        raise ParameterError(f"{where}: directory {path.parent} does not exist")
    write_text_atomic(path, text)
