"""Reader and writer of LOG_FORMAT.md runs (pneumatic-arm-log/1).

A run is ``NAME.csv`` (a header of column names, then one sample per line, all fields
decimal numbers) plus the JSON sidecar ``NAME.json``. :func:`read_run` accepts every pair
that follows /work/shared/LOG_FORMAT.md and rejects every other one with a single
:class:`~lab.errors.LogFormatError` whose one-line message names the file and the
column, key or row (rows are line numbers of the file, the header is row 1).
:func:`write_run` checks what it is given with the very same code before it writes, and
writes both files or neither.

Decisions on points the page leaves open (each enforced below):

- A UTF-8 byte-order mark is rejected: the page puts the header on the first line, and the
  reference checker ``shared/tools/validate_log.py`` rejects such files too (its header
  then starts with ``"\\ufefft"``).
- Line ends may be LF, CRLF or CR; one newline after the last sample is optional; an empty
  line anywhere else, at the end included, is an error (the reference checker reads it as
  a row with 0 fields).
- Column names are taken verbatim: a name padded with whitespace is an error, not stripped.
- ``nan`` (any case, optionally signed, as C's printf writes ``-nan``) is accepted in
  optional and unknown columns only; ``inf`` never, nor a number that overflows to it.
- ``robot`` is any non-empty string, exposed as :attr:`Run.robot`: the page defines it as
  an id, so which ids a consumer supports is the consumer's decision.
- Integers of the sidecar (joint numbers) may be written as integral JSON floats (``1.0``).
- JSON that the RFC leaves ambiguous or forbids is rejected: duplicate keys, ``NaN``,
  ``Infinity``, and nesting too deep for the parser (a one-line error, not a RecursionError).
- The writer records the SHA-256 of the CSV's bytes in the sidecar (key ``csv_sha256``, an
  unknown key to the page, so other readers ignore it) and moves the CSV into place first, the
  sidecar last. When the key is present the reader checks it, after every other check: a kill
  between the two moves leaves the new CSV beside the old sidecar, which is then refused
  instead of read as a valid pair. The key is not part of :attr:`Run.meta`.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import os
import re
import secrets
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.errors import LogFormatError
from lab.report_files import strict_json_loads

FORMAT = "pneumatic-arm-log/1"
REQUIRED_COLUMNS: tuple[str, ...] = ("t",) + tuple(f"{name}{j}" for name in ("q", "pa", "pb", "i") for j in (1, 2, 3))
OPTIONAL_COLUMNS: tuple[str, ...] = (
    ("ps", "fx", "fy", "fz")
    + tuple(f"q_ref{j}" for j in (1, 2, 3))
    + tuple(f"tau_ref{j}" for j in (1, 2, 3))
    + ("x_ref", "y_ref", "z_ref", "fz_ref")
)
EXPERIMENTS: tuple[str, ...] = (
    "valve_fill",
    "valve_exhaust",
    "torque_sine",
    "trajectory",
    "hybrid_force",
    "free",
)
VALVE_EXPERIMENTS: tuple[str, ...] = ("valve_fill", "valve_exhaust")

P_ABS_MIN_PA = 5e4  # [Pa] lowest plausible absolute pressure (exclusive)
P_ABS_MAX_PA = 1.2e6  # [Pa] highest plausible absolute pressure (exclusive)
I_MAX_MA = 10.001  # [mA] driver range ±10 mA (ROBOT_SPEC.md) plus rounding slack
SUPPLY_PRESSURE_PA = 790825.0  # [Pa] default regulator setting, ROBOT_SPEC.md
P_ATM_PA = 101325.0  # [Pa] default exhaust pressure, ROBOT_SPEC.md
T_SUPPLY_K = 293.15  # [K] default supply temperature, ROBOT_SPEC.md
CSV_HASH_KEY = "csv_sha256"  #: sidecar key: SHA-256 (hex) of the CSV's bytes, written by write_run
STALE_TEMP_S = 3600.0  #: [s] a writer's temporary older than this is a leftover of a killed write: swept

_PRESSURE_COLUMNS = tuple(f"p{c}{j}" for c in "ab" for j in (1, 2, 3))
_CURRENT_COLUMNS = ("i1", "i2", "i3")
_NUMBER = r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"  # ASCII only
_NAN = r"[+-]?[nN][aA][nN]"
_FIELD = re.compile(rf"(?:{_NUMBER}|{_NAN})")


@dataclass(frozen=True, eq=False)  # arrays have no truth value: compare by identity
class Run:
    """One run as read from disk.

    ``columns`` holds every column of the CSV (unknown ones too) in file order, each a 1-D
    float array of length :attr:`n_samples`; ``meta`` is the sidecar with the defaults of
    its optional keys filled in (``locked_joints``, ``supply_pressure_pa``, ``ambient``,
    ``contact``); unknown keys are kept.
    """

    csv_path: Path
    columns: dict[str, np.ndarray]
    meta: dict

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"{self.csv_path}: no column {name!r}") from None

    def has(self, name: str) -> bool:
        """Whether the file has column ``name``."""
        return name in self.columns

    @property
    def n_samples(self) -> int:
        return len(self.columns["t"])

    @property
    def t(self) -> np.ndarray:
        """Sample times [s], shape ``(n,)``."""
        return self.columns["t"]

    def _stack(self, prefix: str) -> np.ndarray:
        return np.column_stack([self.columns[f"{prefix}{j}"] for j in (1, 2, 3)])

    @property
    def q(self) -> np.ndarray:
        """Joint angles [rad], shape ``(n, 3)``."""
        return self._stack("q")

    @property
    def pa(self) -> np.ndarray:
        """Chamber A pressures [Pa absolute], shape ``(n, 3)``."""
        return self._stack("pa")

    @property
    def pb(self) -> np.ndarray:
        """Chamber B pressures [Pa absolute], shape ``(n, 3)``."""
        return self._stack("pb")

    @property
    def i_ma(self) -> np.ndarray:
        """Valve currents [mA], held from row k until row k+1, shape ``(n, 3)``."""
        return self._stack("i")

    @property
    def robot(self) -> str:
        return self.meta["robot"]

    @property
    def experiment(self) -> str:
        return self.meta["experiment"]


# ---------------------------------------------------------------------------- sidecar


def _sidecar_path(csv_path: Path) -> Path:
    side = csv_path.with_suffix(".json")
    if side == csv_path:
        raise LogFormatError(f"{csv_path}: a run's CSV cannot have the suffix .json")
    return side


def _is_number(x: Any) -> bool:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an int too large for a float
        return False


def _integer(x: Any) -> int | None:
    """``x`` as an int when it is an integral JSON number (``2`` or ``2.0``), else None."""
    if _is_number(x) and float(x).is_integer():
        return int(x)
    return None


def _pressure_problem(value: float) -> str | None:
    if P_ABS_MIN_PA < value < P_ABS_MAX_PA:
        return None
    hint = (
        " (values near or below 0 look like gauge pressure, or a unit other than Pa)"
        if value <= P_ABS_MIN_PA
        else " (a unit other than Pa?)"
    )
    return f"{value!r} is not an absolute pressure in Pa: expected {P_ABS_MIN_PA:g} < p < {P_ABS_MAX_PA:g}{hint}"


def _parse_sidecar(text: str, where: str) -> dict:
    """Parse and check a sidecar's text; return it with the optional defaults filled in."""
    if text.startswith("\ufeff"):
        raise LogFormatError(f"{where}: starts with a UTF-8 byte-order mark; save it without BOM")
    try:
        meta = strict_json_loads(text)
    except json.JSONDecodeError as e:
        raise LogFormatError(f"{where}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except ValueError as e:  # duplicate key, NaN, Infinity
        raise LogFormatError(f"{where}: invalid JSON: {e}") from None
    except RecursionError:
        raise LogFormatError(f"{where}: invalid JSON: nested too deeply for a sidecar") from None
    return _check_meta(meta, where)


def _check_meta(meta: Any, where: str) -> dict:
    def bad(key: str, problem: str) -> LogFormatError:
        return LogFormatError(f"{where}: key '{key}' {problem}")

    if not isinstance(meta, Mapping):
        raise LogFormatError(f"{where}: the sidecar must be a JSON object, not {type(meta).__name__}")
    for key in ("format", "robot", "experiment", "sample_rate_hz"):
        if key not in meta:
            raise LogFormatError(f"{where}: missing required key '{key}'")
    out = dict(meta)
    if meta["format"] != FORMAT:
        raise bad("format", f"is {meta['format']!r}, expected {FORMAT!r}")
    robot = meta["robot"]
    if not isinstance(robot, str) or not robot.strip():
        raise bad("robot", f"must be a non-empty string (e.g. 'pneumatic_3r'), got {robot!r}")
    if meta["experiment"] not in EXPERIMENTS:
        raise bad(
            "experiment",
            f"is {meta['experiment']!r}, expected one of {list(EXPERIMENTS)}",
        )
    rate = meta["sample_rate_hz"]
    if not (_is_number(rate) and rate > 0):
        raise bad("sample_rate_hz", f"must be a positive number of Hz, got {rate!r}")

    joints = meta.get("locked_joints", [])
    ints = [_integer(j) for j in joints] if isinstance(joints, list) else [None]
    if None in ints or any(not 1 <= j <= 3 for j in ints) or len(set(ints)) != len(ints):
        raise bad("locked_joints", f"must be a list of distinct joints 1..3, got {joints!r}")
    out["locked_joints"] = ints

    supply = meta.get("supply_pressure_pa", SUPPLY_PRESSURE_PA)
    if not _is_number(supply):
        raise bad("supply_pressure_pa", f"must be a number of Pa, got {supply!r}")
    if problem := _pressure_problem(supply):
        raise bad("supply_pressure_pa", f"= {problem}")
    out["supply_pressure_pa"] = supply

    ambient = meta.get("ambient", {})
    if not isinstance(ambient, Mapping):
        raise bad("ambient", f"must be an object, got {ambient!r}")
    ambient = {"p_atm_pa": P_ATM_PA, "T_K": T_SUPPLY_K, **ambient}
    p_atm, temp = ambient["p_atm_pa"], ambient["T_K"]
    if not _is_number(p_atm):
        raise bad("ambient.p_atm_pa", f"must be a number of Pa, got {p_atm!r}")
    if problem := _pressure_problem(p_atm):
        raise bad("ambient.p_atm_pa", f"= {problem}")
    if not (_is_number(temp) and temp > 0):
        raise bad("ambient.T_K", f"must be a positive number of kelvins, got {temp!r}")
    out["ambient"] = ambient

    contact = meta.get("contact")
    if contact is not None:
        if not isinstance(contact, Mapping):
            raise bad("contact", f"must be null or an object, got {contact!r}")
        if not _is_number(contact.get("plane_z_m")):
            raise bad(
                "contact.plane_z_m",
                f"must be a number of m, got {contact.get('plane_z_m')!r}",
            )
        normal = contact.get("normal")
        if not (isinstance(normal, list) and len(normal) == 3 and all(map(_is_number, normal)) and any(n != 0 for n in normal)):
            raise bad(
                "contact.normal",
                f"must be a non-zero list of 3 numbers, got {normal!r}",
            )
    out["contact"] = contact

    if "description" in meta and not isinstance(meta["description"], str):
        raise bad("description", f"must be a string, got {meta['description']!r}")

    if meta["experiment"] in VALVE_EXPERIMENTS and "valve_test" not in meta:
        raise LogFormatError(f"{where}: missing key 'valve_test', required for {meta['experiment']} runs")
    if meta["experiment"] in VALVE_EXPERIMENTS:  # elsewhere the key means nothing: kept
        out["valve_test"] = _check_valve_test(meta["valve_test"], meta["experiment"], bad)
    return out


def _check_valve_test(test: Any, experiment: str, bad) -> dict:
    if not isinstance(test, Mapping):
        raise bad("valve_test", f"must be an object, got {test!r}")
    joint = _integer(test.get("joint"))
    if joint is None or not 1 <= joint <= 3:
        raise bad("valve_test.joint", f"must be a joint 1..3, got {test.get('joint')!r}")
    chamber = test.get("chamber")
    if chamber not in ("a", "b"):
        raise bad("valve_test.chamber", f"must be 'a' or 'b', got {chamber!r}")
    i = test.get("current_ma")
    if not (_is_number(i) and 0 < abs(i) <= I_MAX_MA):
        raise bad(
            "valve_test.current_ma",
            f"must be a non-zero number of mA with |i| <= {I_MAX_MA}, got {i!r}",
        )
    # Sign: the page fixes "positive fills A, negative fills B". A valve_fill run of
    # chamber a therefore needs i > 0 and of chamber b i < 0. A current that fills a
    # chamber cannot exhaust it, and i != 0 (no sign, no flow), so a valve_exhaust run of
    # chamber a needs i < 0 and of chamber b i > 0 (ROBOT_SPEC.md's port logic agrees:
    # i > 0: A fills, B exhausts). Any other sign contradicts the run's own description.
    positive = (chamber == "a") == (experiment == "valve_fill")
    if (i > 0) != positive:
        action = "fills" if experiment == "valve_fill" else "exhausts"
        raise bad(
            "valve_test.current_ma",
            f"is {i!r} but chamber {chamber} {action} with a "
            f"{'positive' if positive else 'negative'} current "
            "(LOG_FORMAT.md: positive fills A, negative fills B)",
        )
    return {**test, "joint": joint}


# -------------------------------------------------------------------------------- CSV


def _parse_csv(text: str, where: str) -> dict[str, np.ndarray]:
    """Parse and check a run's CSV text; return its columns in file order."""
    if text.startswith("\ufeff"):
        raise LogFormatError(
            f"{where}: starts with a UTF-8 byte-order mark; the header must be the first bytes of the file (save it without BOM)"
        )
    if not text:
        raise LogFormatError(f"{where}: empty file, expected a header line")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline that ends the last line
    names = _check_header(lines[0], where)
    ncols = len(names)
    row_re = re.compile(rf"{_FIELD.pattern}(?:,{_FIELD.pattern}){{{ncols - 1}}}")
    match = row_re.fullmatch
    body = lines[1:]
    for k, line in enumerate(body):
        if match(line) is None:
            _explain_row(line, k + 2, names, where)
    n = len(body)
    if n < 2:
        raise LogFormatError(f"{where}: {n} sample{'' if n == 1 else 's'}; a run needs at least 2")
    values = np.array(",".join(body).split(","), dtype=float).reshape(n, ncols)
    _check_values(values, names, where)
    return {name: np.ascontiguousarray(values[:, c]) for c, name in enumerate(names)}


def _check_header(header: str, where: str) -> list[str]:
    if header.startswith("#"):
        raise LogFormatError(f"{where}: row 1: comment lines are not allowed, expected the header")
    if not header.strip():
        raise LogFormatError(f"{where}: row 1: empty line, expected the header")
    if '"' in header:
        raise LogFormatError(f"{where}: row 1 (header): quoting is not allowed, found '\"'")
    names = header.split(",")
    seen: dict[str, int] = {}
    for c, name in enumerate(names, start=1):
        if not name:
            raise LogFormatError(f"{where}: row 1 (header): column {c} has an empty name")
        if name != name.strip():
            raise LogFormatError(f"{where}: row 1 (header): column name {name!r} is padded with whitespace")
        if name in seen:
            raise LogFormatError(f"{where}: row 1 (header): duplicate column '{name}' (columns {seen[name]} and {c})")
        seen[name] = c
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        lower = {name.lower(): name for name in names}
        near = [f"{lower[m.lower()]!r}" for m in missing if m.lower() in lower]
        hint = f" (found {', '.join(near)}: names are case-sensitive)" if near else ""
        raise LogFormatError(f"{where}: missing required column(s) {', '.join(map(repr, missing))}{hint}")
    return names


def _explain_row(line: str, row: int, names: list[str], where: str) -> None:
    """Raise the error of a data line that the row pattern rejected."""
    if not line:
        raise LogFormatError(f"{where}: row {row}: empty line")
    if line.startswith("#"):
        raise LogFormatError(f"{where}: row {row}: comment lines are not allowed")
    fields = line.split(",")
    if len(fields) != len(names):
        raise LogFormatError(
            f"{where}: row {row}: {len(fields)} field{'' if len(fields) == 1 else 's'}, the header has {len(names)} columns"
        )
    for name, field in zip(names, fields):
        if _FIELD.fullmatch(field):
            continue
        if not field:
            problem = "empty field"
        elif field.strip().lower().lstrip("+-") in ("inf", "infinity"):
            problem = f"{field!r} is not allowed (infinite values cannot be logged)"
        elif field != field.strip():
            problem = f"{field!r} is not a decimal number (no spaces allowed)"
        else:
            problem = f"{field!r} is not a decimal number"
        raise LogFormatError(f"{where}: row {row}, column '{name}': {problem}")
    # unreachable: a line of decimal fields, as many as the header's, matches the pattern
    raise LogFormatError(f"{where}: row {row}: not a row of decimal numbers")


def _check_values(values: np.ndarray, names: list[str], where: str) -> None:
    index = {name: c for c, name in enumerate(names)}

    def first(bad: np.ndarray, cols: list[str], problem) -> None:
        """Raise for the first row (then column) where ``bad`` (n, len(cols)) is set."""
        if bad.any():
            r, c = np.argwhere(bad)[0]
            v = float(values[r, index[cols[c]]])
            raise LogFormatError(f"{where}: row {r + 2}, column '{cols[c]}': {problem(v)}")

    first(np.isinf(values), names, lambda v: f"value too large, it overflows to {v!r}")
    req = [index[c] for c in REQUIRED_COLUMNS]
    first(
        np.isnan(values[:, req]),
        list(REQUIRED_COLUMNS),
        lambda v: "nan in a required column",
    )
    t = values[:, index["t"]]
    steps = np.nonzero(~(np.diff(t) > 0))[0]
    if steps.size:
        r = steps[0] + 1
        raise LogFormatError(
            f"{where}: row {r + 2}, column 't': {float(t[r])!r} s is not after "
            f"{float(t[r - 1])!r} s of row {r + 1} (t must be strictly increasing)"
        )
    pcols = list(_PRESSURE_COLUMNS) + (["ps"] if "ps" in index else [])
    p = values[:, [index[c] for c in pcols]]
    with np.errstate(invalid="ignore"):
        bad_p = ~((p > P_ABS_MIN_PA) & (p < P_ABS_MAX_PA)) & ~np.isnan(p)
    first(bad_p, pcols, _pressure_problem)
    i = values[:, [index[c] for c in _CURRENT_COLUMNS]]
    first(
        np.abs(i) > I_MAX_MA,
        list(_CURRENT_COLUMNS),
        lambda v: f"{v!r} mA is beyond the ±10 mA range of the valve driver (|i| <= {I_MAX_MA})",
    )


# ----------------------------------------------------------------------------- public


def read_run(csv_path: str | Path) -> Run:
    """Read ``csv_path`` and its sidecar; raise :class:`LogFormatError` unless both follow
    LOG_FORMAT.md."""
    path = Path(csv_path)
    side = _sidecar_path(path)
    csv_text = _read_text(path, "file not found")
    side_text = _read_text(side, f"missing sidecar: {path.name} needs {side.name} beside it")
    meta = _parse_sidecar(side_text, str(side))
    columns = _parse_csv(csv_text, str(path))
    recorded = meta.pop(CSV_HASH_KEY, None)
    if recorded is not None and recorded != _sha256(csv_text):
        raise LogFormatError(
            f"{side}: key '{CSV_HASH_KEY}' does not match {path.name}: the CSV was replaced or edited after this "
            "sidecar was written (an interrupted write?); remove the key to accept the CSV as it is"
        )
    _check_supply_is_absolute(columns, meta, str(path))
    return Run(csv_path=path, columns=columns, meta=meta)


#: ``ps`` whose 95th percentile is this close (a fraction of the supply) to the supply less one
#: atmosphere reads gauge pressure: a supply sags under flow but returns to its setting at rest.
GAUGE_MATCH = 0.02


def _check_supply_is_absolute(columns: Mapping[str, np.ndarray], meta: Mapping, where: str) -> None:
    """Raise if the ``ps`` column sits one atmosphere below the sidecar's supply setting (gauge
    pressures: every pressure column passes the plausibility range at these levels)."""
    ps = columns.get("ps")
    if ps is None or not np.isfinite(ps).any():
        return
    supply, p_atm = meta["supply_pressure_pa"], meta["ambient"]["p_atm_pa"]
    top = float(np.nanpercentile(ps, 95.0))
    if abs(top - (supply - p_atm)) <= GAUGE_MATCH * supply:
        raise LogFormatError(
            f"{where}: column 'ps' peaks at {top:.0f} Pa, one atmosphere below the sidecar's supply_pressure_pa = "
            f"{supply:.0f} Pa: gauge pressures? LOG_FORMAT.md wants absolute pascals in 'ps', 'pa1'..'pb3' "
            f"(add {p_atm:.0f} Pa); or, if the supply was really set lower, give that setting as supply_pressure_pa"
        )


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _read_text(path: Path, missing: str) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{path}: {missing}") from None
    except OSError as e:
        raise LogFormatError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise LogFormatError(f"{path}: row {line}: not UTF-8 text (byte 0x{data[e.start]:02x})") from None


def write_run(csv_path: str | Path, columns: Mapping[str, Any], meta: Mapping) -> None:
    """Write ``columns`` and ``meta`` as the run ``csv_path`` (+ its ``.json`` sidecar).

    Required columns come first in the canonical order, then the others in the given order;
    numbers are written with ``repr`` (shortest exact decimal). ``meta`` keeps its key
    order, with ``format`` set to :data:`FORMAT`. Both files are checked with the reader's
    code first, written to temporaries and moved into place: on any failure nothing is
    left behind and an existing pair is untouched. The CSV is moved into place before the
    sidecar, which records the CSV's hash (``csv_sha256``): a reader never takes a CSV and a
    sidecar of two different writes for a pair. Temporaries of killed writes are swept.
    """
    path = Path(csv_path)
    side = _sidecar_path(path)
    where = f"{path} (not written)"
    if not path.parent.is_dir():
        raise LogFormatError(f"{where}: directory {path.parent} does not exist")
    csv_text = _format_csv(columns, where)
    _parse_csv(csv_text, where)
    side_where = f"{side} (not written)"
    if not isinstance(meta, Mapping):
        raise LogFormatError(f"{side_where}: meta must be a mapping, got {type(meta).__name__}")
    meta_out = {"format": FORMAT, **meta}
    meta_out["format"] = FORMAT
    meta_out[CSV_HASH_KEY] = _sha256(csv_text)
    try:
        meta_out = _jsonable(meta_out, "", side_where)
    except RecursionError:
        raise LogFormatError(f"{side_where}: meta is nested too deeply") from None
    json_text = json.dumps(meta_out, indent=2, ensure_ascii=False) + "\n"
    _parse_sidecar(json_text, side_where)
    _sweep_temporaries(path, side)
    _write_pair([(path, csv_text), (side, json_text)])


def _format_csv(columns: Mapping[str, Any], where: str) -> str:
    if not isinstance(columns, Mapping):
        raise LogFormatError(f"{where}: columns must be a mapping of name to values")
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise LogFormatError(f"{where}: missing required column(s) {', '.join(map(repr, missing))}")
    order = list(REQUIRED_COLUMNS) + [c for c in columns if c not in REQUIRED_COLUMNS]
    arrays = []
    for name in order:
        if not isinstance(name, str) or any(ch in name for ch in ',"\r\n'):
            raise LogFormatError(f'{where}: column name {name!r} must be a string without , " or newlines')
        values = np.asarray(columns[name])
        if values.ndim != 1 or values.dtype.kind not in "biuf":
            raise LogFormatError(
                f"{where}: column '{name}' must be a 1-D array of real numbers, got shape {values.shape} of {values.dtype}"
            )
        if len(values) != len(arrays[0] if arrays else values):
            raise LogFormatError(f"{where}: column '{name}' has {len(values)} values, 't' has {len(arrays[0])}")
        arrays.append([repr(x) for x in values.astype(float).tolist()])
    lines = [",".join(order)] + [",".join(row) for row in zip(*arrays)]
    return "\n".join(lines) + "\n"


def _jsonable(obj: Any, key: str, where: str) -> Any:
    """``obj`` as plain JSON values (numpy scalars and arrays converted); non-finite numbers
    and unknown types raise, naming the key."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    elif isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise LogFormatError(f"{where}: key '{key}' is {obj!r}; JSON has no NaN/Infinity")
        return obj
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v, f"{key}.{k}" if key else str(k), where) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, f"{key}[{n}]", where) for n, v in enumerate(obj)]
    raise LogFormatError(f"{where}: key '{key}' holds a {type(obj).__name__}, not JSON")


def _write_pair(files: list[tuple[Path, str]]) -> None:
    """Write each (target, text) to a temporary beside it, then move them all into place;
    on failure restore what was there and remove every temporary."""
    temps: list[Path] = []
    moved: list[tuple[Path, Path | None]] = []  # (target, backup of the old file)
    try:
        for target, text in files:
            temps.append(_temp_name(target, "tmp"))
            fd = os.open(temps[-1], os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            with open(fd, "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
        for (target, _), temp in zip(files, temps):
            backup = None
            if target.exists():
                backup = _temp_name(target, "bak")
                try:
                    os.link(target, backup)  # the old file survives os.replace
                except OSError:
                    shutil.copy2(target, backup)
            moved.append((target, backup))
            os.replace(temp, target)
    except BaseException:
        for target, backup in reversed(moved):
            try:
                if backup is None:
                    target.unlink(missing_ok=True)
                else:
                    os.replace(backup, target)
            except OSError:
                pass
        raise
    finally:
        for leftover in temps + [b for _, b in moved if b is not None]:
            try:
                leftover.unlink(missing_ok=True)
            except OSError:
                pass


def _temp_name(target: Path, kind: str) -> Path:
    return target.with_name(f".{target.name}.{secrets.token_hex(6)}.{kind}")


def _sweep_temporaries(*targets: Path) -> None:
    """Remove the temporaries (``_temp_name``) of these targets that a killed write left behind."""
    old = time.time() - STALE_TEMP_S
    for target in targets:
        pattern = re.compile(rf"\.{re.escape(target.name)}\.[0-9a-f]{{12}}\.(?:tmp|bak)")
        for entry in os.scandir(target.parent):
            try:
                if pattern.fullmatch(entry.name) and entry.stat(follow_symlinks=False).st_mtime < old:
                    os.unlink(entry.path)
            except OSError:
                pass
