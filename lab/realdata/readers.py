"""Readers of the measured cylinders of ``shared/data/evazillen/`` (SOURCE.md there).

Two file kinds, neither in LOG_FORMAT.md:

- **friction runs** ``<seal>_<p>bar.csv``: tab-separated, no header, 7 columns (time [ms],
  laser [V], pressure sensor [V], load cell [V], position [mm], gauge pressure [bar], force [N]);
- **chamber runs** ``<material>.csv``: semicolon-separated, no header, 3 columns (time [ms] written
  with "." as a thousands separator *and* before the three decimals, so ``1.003.000`` is 1003 ms,
  pressure sensor [V], gauge pressure [bar]).

Both accept LF, CRLF or CR line ends and an optional newline after the last row; anything else
(an empty line, a comment, a missing or extra field, a field that is not a decimal number, time
that does not increase, a gauge pressure outside the physical range) raises one
:class:`RealDataError` whose one-line message names the file, the row (the line number) and,
where it applies, the column, in the words of :mod:`lab.logs`.

:func:`resample` puts a run on a uniform grid (the median sample interval), cut into segments at
the gaps of the logger (SOURCE.md: "10 ms nominal, with jitter"; a few stalls of 60-2700 ms), and
:func:`velocity` differentiates each segment with a quadratic Savitzky-Golay filter.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from lab.errors import LabError

FRICTION_COLUMNS: tuple[str, ...] = (
    "time_ms",
    "laser_v",
    "pressure_v",
    "load_cell_v",
    "position_mm",
    "gauge_bar",
    "force_n",
)
CHAMBER_COLUMNS: tuple[str, ...] = ("time_ms", "pressure_v", "gauge_bar")
GAUGE_RANGE_BAR = (-1.01325, 16.0)  #: a gauge pressure outside this is not a pressure in bar (exclusive)
GAP_FACTOR = 5.0  #: a sample interval longer than this many median intervals starts a new segment
VELOCITY_WINDOW_S = 0.11  #: Savitzky-Golay window of the differentiator, about this long [s] ...
VELOCITY_POLYORDER = 2  #: ... quadratic: its slope at the centre is the local least-squares slope
MIN_WINDOW = 5  #: samples, at least

#: Nominal bores of the shipped seals (SOURCE.md) [mm]; other names: a "<D>mm" in the name, or --bore-mm.
KNOWN_BORES_MM: dict[str, float] = {"O-ring": 25.0, "X-ring257": 25.7, "NAP310": 25.0}

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_THOUSANDS_MS = re.compile(r"[0-9]{1,3}(?:\.[0-9]{3})+")
_FRICTION_NAME = re.compile(r"(?P<seal>.+?)[_ -]+(?P<bar>[0-9]+(?:[.,][0-9]+)?) ?(?:bar|b)(?:[_ -](?P<tag>.+))?", re.IGNORECASE)
_BORE_IN_NAME = re.compile(r"(?<![0-9.])(?P<mm>[0-9]+(?:\.[0-9]+)?) ?mm(?![a-z])", re.IGNORECASE)


class RealDataError(LabError, ValueError):
    """A measured-cylinder file that cannot be read or used; the one-line message names the file
    and the row and column where they apply."""


@dataclass(frozen=True, eq=False)  # arrays have no truth value: compare by identity
class FrictionRun:
    """One friction run as read (SI units; arrays of shape ``(n,)``, rows in file order)."""

    path: Path
    seal: str  #: the name before ``_<p>bar``
    nominal_bar: float  #: the regulator setting of the name [bar gauge]
    t_s: np.ndarray
    position_m: np.ndarray  #: increasing = pushed in (SOURCE.md)
    gauge_pa: np.ndarray  #: chamber gauge pressure [Pa]
    force_n: np.ndarray  #: on the rod, from the load cell [N]

    @property
    def n_samples(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, eq=False)
class ChamberRun:
    """One closed-chamber run as read (SI units, gauge pressure)."""

    path: Path
    material: str  #: the file name without ``.csv``
    t_s: np.ndarray
    gauge_pa: np.ndarray

    @property
    def n_samples(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, eq=False)
class Segment:
    """A stretch of a run without logger gaps, on a uniform grid, with the smoothed velocity."""

    t_s: np.ndarray
    position_m: np.ndarray  #: interpolated (not smoothed)
    velocity_m_s: np.ndarray  #: Savitzky-Golay derivative
    gauge_pa: np.ndarray
    force_n: np.ndarray


@dataclass(frozen=True, eq=False)
class Resampled:
    """A friction run on a uniform grid: its segments concatenated, and how they were made."""

    run: FrictionRun
    dt_s: float
    window: int  #: Savitzky-Golay window [samples]
    segments: tuple[Segment, ...]
    n_gaps: int  #: logger gaps that cut the run
    n_dropped: int  #: raw samples of segments too short for the window

    def _cat(self, name: str) -> np.ndarray:
        return np.concatenate([getattr(s, name) for s in self.segments])

    @property
    def t_s(self) -> np.ndarray:
        return self._cat("t_s")

    @property
    def position_m(self) -> np.ndarray:
        return self._cat("position_m")

    @property
    def velocity_m_s(self) -> np.ndarray:
        return self._cat("velocity_m_s")

    @property
    def gauge_pa(self) -> np.ndarray:
        return self._cat("gauge_pa")

    @property
    def force_n(self) -> np.ndarray:
        return self._cat("force_n")

    @property
    def n_samples(self) -> int:
        return sum(len(s.t_s) for s in self.segments)


# ------------------------------------------------------------------------------ file names


def parse_friction_name(path: str | Path) -> tuple[str, float]:
    """``(seal, pressure_bar)`` of a friction file name ``<seal>_<p>bar.csv``; RealDataError otherwise.

    Any seal name is accepted (PK, KDN, NAPN, Kidney_lc, "T3_25mm_PK", ...); the pressure is the
    regulator setting of the name, which groups the runs and picks the held-out one. A tag after the
    pressure (``Kidney_2bar_tweederun.csv``, a second run) is allowed: that run joins its seal's others.
    """
    stem = Path(path).stem
    m = _FRICTION_NAME.fullmatch(stem.strip())
    if m is None:
        raise RealDataError(
            f"{path}: the file name does not end in _<pressure>bar (e.g. O-ring_3bar.csv), so its seal and pressure are unknown"
        )
    return m.group("seal"), float(m.group("bar").replace(",", "."))


def bore_from_name(seal: str) -> float | None:
    """The nominal bore [mm] of a seal: SOURCE.md's table, else a ``<D>mm`` in the name, else None."""
    if seal in KNOWN_BORES_MM:
        return KNOWN_BORES_MM[seal]
    m = _BORE_IN_NAME.search(seal)
    return float(m.group("mm")) if m else None


# ----------------------------------------------------------------------------------- text


def _read_lines(path: Path) -> list[str]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RealDataError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise RealDataError(f"{path}: is a directory, expected a data file") from None
    except OSError as e:
        raise RealDataError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise RealDataError(f"{path}: row {line}: not text (byte 0x{data[e.start]:02x})") from None
    if text.startswith("\ufeff"):
        raise RealDataError(f"{path}: row 1: starts with a UTF-8 byte-order mark; the data must be the first bytes")
    if not text:
        raise RealDataError(f"{path}: empty file")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline that ends the last row
    return lines


def _split_rows(path: Path, lines: list[str], sep: str, names: tuple[str, ...], kind: str, other: str) -> list[list[str]]:
    """The fields of every row; raise for the first row that is not ``len(names)`` fields."""
    n = len(names)
    rows = []
    for k, line in enumerate(lines, start=1):
        fields = line.split(sep)
        if len(fields) == n:
            rows.append(fields)
            continue
        if not line.strip():
            raise RealDataError(f"{path}: row {k}: empty line")
        if line.lstrip().startswith("#"):
            raise RealDataError(f"{path}: row {k}: comment lines are not allowed")
        seps = {"\t": "tab", ";": "semicolon", ",": "comma"}
        found = [w for s, w in seps.items() if s != sep and s in line]
        hint = f" (it has {found[0]}s: {other}?)" if found and len(fields) == 1 else ""
        raise RealDataError(
            f"{path}: row {k}: {len(fields)} {seps[sep]}-separated field{'' if len(fields) == 1 else 's'}, "
            f"a {kind} has {n} ({', '.join(names)}){hint}"
        )
    if not rows:
        raise RealDataError(f"{path}: no rows")
    return rows


def _field_problem(field: str) -> str:
    if not field:
        return "empty field"
    if field != field.strip():
        return f"{field!r} is not a decimal number (no spaces allowed)"
    if field.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        return f"{field!r} is not allowed (a measurement must be a finite number)"
    return f"{field!r} is not a decimal number"


def _where(path: Path, row: int, col: int, names: tuple[str, ...]) -> str:
    return f"{path}: row {row}, column {col + 1} ({names[col]})"


def _numbers(path: Path, rows: list[list[str]], names: tuple[str, ...], cols: range) -> np.ndarray:
    """The decimal fields of columns ``cols`` as floats, shape ``(n, len(cols))``."""
    match = _NUMBER.fullmatch
    for k, fields in enumerate(rows, start=1):
        for c in cols:
            if match(fields[c]) is None:
                raise RealDataError(f"{_where(path, k, c, names)}: {_field_problem(fields[c])}")
    out = np.array([[float(f[c]) for c in cols] for f in rows], dtype=float)
    bad = ~np.isfinite(out)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise RealDataError(f"{_where(path, r + 1, cols[c], names)}: {rows[r][cols[c]]!r} overflows to infinity")
    return out


def _check_time(path: Path, t_ms: np.ndarray, names: tuple[str, ...]) -> None:
    steps = np.nonzero(~(np.diff(t_ms) > 0))[0]
    if steps.size:
        r = int(steps[0]) + 1  # 0-based index of the offending row
        raise RealDataError(
            f"{_where(path, r + 1, 0, names)}: {t_ms[r]:g} ms is not after {t_ms[r - 1]:g} ms of row {r} "
            "(time must be strictly increasing)"
        )


def _check_gauge(path: Path, bar: np.ndarray, col: int, names: tuple[str, ...]) -> None:
    lo, hi = GAUGE_RANGE_BAR
    bad = np.nonzero(~((bar > lo) & (bar < hi)))[0]
    if bad.size:
        r = int(bad[0])
        raise RealDataError(
            f"{_where(path, r + 1, col, names)}: {bar[r]:g} is not a gauge pressure in bar (expected {lo:g} < p < {hi:g})"
        )


# ---------------------------------------------------------------------------- the readers


def read_friction_run(path: str | Path) -> FrictionRun:
    """Read a friction run ``<seal>_<p>bar.csv`` (module docstring); RealDataError unless it follows SOURCE.md."""
    path = Path(path)
    seal, bar = parse_friction_name(path)
    names = FRICTION_COLUMNS
    rows = _split_rows(path, _read_lines(path), "\t", names, "friction run", "a chamber run for 'real-data leakage'")
    values = _numbers(path, rows, names, range(len(names)))
    if len(rows) < 2:
        raise RealDataError(f"{path}: 1 row; a friction run needs at least 2")
    _check_time(path, values[:, 0], names)
    _check_gauge(path, values[:, 5], 5, names)
    return FrictionRun(
        path=path,
        seal=seal,
        nominal_bar=bar,
        t_s=values[:, 0] * 1e-3,
        position_m=values[:, 4] * 1e-3,
        gauge_pa=values[:, 5] * 1e5,
        force_n=values[:, 6].copy(),
    )


def parse_thousands_ms(field: str) -> float | None:
    """``"1.003.000"`` -> 1003.0 ms (SOURCE.md: "." separates thousands and the three decimals); None if not that form."""
    if _THOUSANDS_MS.fullmatch(field) is None:
        return None
    return int(field.replace(".", "")) / 1000.0


def read_chamber_run(path: str | Path) -> ChamberRun:
    """Read a closed-chamber run ``<material>.csv`` (module docstring); RealDataError unless it follows SOURCE.md."""
    path = Path(path)
    names = CHAMBER_COLUMNS
    rows = _split_rows(path, _read_lines(path), ";", names, "chamber run", "a friction run for 'real-data friction'")
    t_ms = np.empty(len(rows))
    for k, fields in enumerate(rows, start=1):
        ms = parse_thousands_ms(fields[0])
        if ms is None:
            if not fields[0]:
                raise RealDataError(f"{_where(path, k, 0, names)}: empty field")
            raise RealDataError(
                f"{_where(path, k, 0, names)}: {fields[0]!r} is not a time in ms written as d.ddd.ddd "
                '(SOURCE.md: "." separates the thousands and the three decimals, 1.003.000 = 1003 ms)'
            )
        t_ms[k - 1] = ms
    values = _numbers(path, rows, names, range(1, len(names)))
    if len(rows) < 2:
        raise RealDataError(f"{path}: 1 row; a chamber run needs at least 2")
    _check_time(path, t_ms, names)
    _check_gauge(path, values[:, 1], 2, names)
    return ChamberRun(path=path, material=path.stem, t_s=t_ms * 1e-3, gauge_pa=values[:, 1] * 1e5)


# ------------------------------------------------------------------------ resampling


def _window(dt_s: float, window_s: float) -> int:
    w = max(MIN_WINDOW, int(round(window_s / dt_s)))
    return w if w % 2 else w + 1


def uniform_segments(t_s: np.ndarray, gap_factor: float = GAP_FACTOR) -> tuple[float, list[tuple[int, int]]]:
    """The median sample interval and the ``[start, stop)`` index ranges between logger gaps
    (an interval longer than ``gap_factor`` median intervals)."""
    dt = np.diff(t_s)
    step = round(float(np.median(dt)), 9)  # the logger's clock is in ms: drop the float noise of the division
    cuts = np.nonzero(dt > gap_factor * step)[0] + 1
    bounds = [0, *cuts.tolist(), len(t_s)]
    return step, list(zip(bounds[:-1], bounds[1:]))


def velocity(position: np.ndarray, dt_s: float, window: int) -> np.ndarray:
    """dx/dt of a uniformly sampled ``position`` by a quadratic Savitzky-Golay differentiator."""
    return savgol_filter(position, window, VELOCITY_POLYORDER, deriv=1, delta=dt_s)


def resample(run: FrictionRun, window_s: float = VELOCITY_WINDOW_S) -> Resampled:
    """``run`` on a uniform grid (its median interval), segment by segment, with the velocity.

    Within a segment the signals are interpolated linearly onto the grid; a segment shorter than
    the differentiator's window is dropped. Raises RealDataError when nothing is left.
    """
    dt, ranges = uniform_segments(run.t_s)
    w = _window(dt, window_s)
    segments, dropped = [], 0
    for a, b in ranges:
        t = run.t_s[a:b]
        n = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
        if n < w + 2:
            dropped += b - a
            continue
        grid = t[0] + dt * np.arange(n)
        x = np.interp(grid, t, run.position_m[a:b])
        segments.append(
            Segment(
                t_s=grid,
                position_m=x,
                velocity_m_s=velocity(x, dt, w),
                gauge_pa=np.interp(grid, t, run.gauge_pa[a:b]),
                force_n=np.interp(grid, t, run.force_n[a:b]),
            )
        )
    if not segments:
        raise RealDataError(
            f"{run.path}: no stretch of {w + 2} samples without a logger gap (longer than {GAP_FACTOR:g} x {dt * 1e3:g} ms)"
        )
    return Resampled(run, dt, w, tuple(segments), len(ranges) - 1, dropped)


def resample_chamber(run: ChamberRun) -> tuple[np.ndarray, np.ndarray]:
    """A chamber run on a uniform grid of its median interval, linear interpolation: ``(t_s, gauge_pa)``.

    The pressure changes slowly against the 0.1 s sampling, so the few long intervals are bridged.
    """
    dt = round(float(np.median(np.diff(run.t_s))), 9)
    n = int(np.floor((run.t_s[-1] - run.t_s[0]) / dt + 1e-9)) + 1
    grid = run.t_s[0] + dt * np.arange(n)
    return grid, np.interp(grid, run.t_s, run.gauge_pa)
