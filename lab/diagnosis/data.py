"""Runs as the diagnosis sees them: read, checked beyond LOG_FORMAT.md, on a uniform grid.

:func:`load_run` reads one run with :func:`lab.logs.read_run` and then applies the checks the
diagnosis needs (each failure is a :class:`DiagnosisInputError`, a
:class:`~lab.errors.LogFormatError` whose one-line message names the file):

- the robot must be ``pneumatic_3r`` (the only arm whose chambers and links are known);
- the run must last at least :data:`MIN_DURATION_S` and hold :data:`MIN_SAMPLES` rows, and
  its duration over its median row spacing must stay within :data:`MAX_GRID_SAMPLES` (checked
  before anything is resampled: a small file whose last ``t`` is far out is refused at once);
- the sidecar must match the CSV: its ``sample_rate_hz`` within 5 % of the rows' median rate,
  every ``locked_joints`` entry still (its encoder moves less than :data:`LOCKED_TOL_RAD`), a
  valve test's joint locked and its ``current_ma`` the current actually logged on that joint;
- an optional column that is all ``nan`` counts as absent; short ``nan`` gaps are bridged.

Only measured signals are used: the encoder angles, the chamber (and supply) pressures, the
commanded currents and the tip force. Rows whose spacing jitters by more than 5 % are
resampled onto the median spacing (signals linearly, the held currents as held).
"""

from __future__ import annotations

import tempfile
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from lab.errors import LogFormatError
from lab.logs import VALVE_EXPERIMENTS, Run, read_run

ROBOT = "pneumatic_3r"
MIN_DURATION_S = 2.0  #: shortest run the diagnosis accepts [s]
MIN_SAMPLES = 200  #: fewest rows it accepts
RATE_TOL = 0.05  #: sidecar rate vs the rows' median rate, relative
JITTER_TOL = 0.05  #: row-spacing jitter beyond which a run is resampled, relative
LOCKED_TOL_RAD = 2e-3  #: a locked joint's encoder may wander this much [rad]
#: most samples one run may put on the diagnosis's uniform grid (duration / median spacing):
#: 200 s at 500 Hz; a diagnosis holds about 20 kB per sample (chamber windows, candidates)
MAX_GRID_SAMPLES = 100_000
MAX_BUNDLE_SAMPLES = 150_000  #: most samples of all runs of one diagnosis together (5 min at 500 Hz)
MAX_ZIP_MEMBERS = 64  #: entries of a zip of runs (a dashboard recording holds 2-4)
MAX_ZIP_BYTES = 200_000_000  #: bytes a zip of runs may unpack to, counted as it is read
FIT_FRACTION = 0.7  #: the first 70 % of each run is fitted, the rest held out


class DiagnosisInputError(LogFormatError):
    """A run the diagnosis cannot use (LOG_FORMAT.md broken, or a sidecar that contradicts its CSV)."""


def savgol(x: np.ndarray, window_s: float, dt: float, order: int = 3, deriv: int = 0) -> np.ndarray:
    """Savitzky-Golay smoothing or derivative along axis 0 over about ``window_s`` [s]."""
    w = int(round(window_s / dt))
    w = max(w, order + 2 + (order % 2 == 0))
    if w % 2 == 0:
        w += 1
    w = min(w, len(x) - (1 - len(x) % 2))
    return savgol_filter(x, w, order, deriv=deriv, delta=dt, axis=0, mode="interp")


def noise_std(x: np.ndarray) -> np.ndarray:
    """Robust white-noise standard deviation of each column, from the MAD of second differences."""
    d2 = np.diff(x, n=2, axis=0)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return 1.4826 * mad / np.sqrt(6.0)


def _fill_nan(t: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    ok = ~np.isnan(x)
    if ok.sum() < max(2, 0.5 * len(x)):
        return None
    return x if ok.all() else np.interp(t, t[ok], x[ok])


@dataclass(eq=False)
class RunData:
    """One run on a uniform grid. Arrays have ``n`` rows; per-joint arrays have 3 columns."""

    path: Path
    meta: dict
    t: np.ndarray  #: (n,) sample times [s]
    q: np.ndarray  #: (n, 3) encoder angles [rad]
    pa: np.ndarray  #: (n, 3) chamber A pressures [Pa abs]
    pb: np.ndarray  #: (n, 3) chamber B pressures [Pa abs]
    i: np.ndarray  #: (n, 3) commanded currents, held over each row [mA]
    ps: np.ndarray | None  #: (n,) measured supply pressure [Pa abs], if logged
    f: np.ndarray | None  #: (n, 3) tip force the robot exerts [N], if logged
    dt: float  #: sample spacing [s]
    resampled: bool = False
    notes: list[str] = field(default_factory=list)
    label: str | None = None  #: the name shown for a run read from a zip ("rec.zip:run.csv")

    @property
    def name(self) -> str:
        return self.label or self.path.name

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def experiment(self) -> str:
        return self.meta["experiment"]

    @property
    def locked(self) -> tuple[int, ...]:
        return tuple(self.meta["locked_joints"])

    @property
    def free(self) -> list[int]:
        """0-based indices of the joints that move."""
        return [j for j in range(3) if j + 1 not in self.locked]

    @property
    def supply_pa(self) -> float:
        return float(self.meta["supply_pressure_pa"])

    @property
    def p_atm_pa(self) -> float:
        return float(self.meta["ambient"]["p_atm_pa"])

    @property
    def t_supply_k(self) -> float:
        return float(self.meta["ambient"]["T_K"])

    @property
    def contact(self) -> dict | None:
        return self.meta.get("contact")

    @property
    def n_fit(self) -> int:
        """Rows [0, n_fit) are fitted, [n_fit, n) held out."""
        return int(round(FIT_FRACTION * self.n))

    @cached_property
    def p(self) -> np.ndarray:
        """(n, 6) chamber pressures, columns A1 A2 A3 B1 B2 B3 [Pa abs]."""
        return np.hstack([self.pa, self.pb])

    @cached_property
    def pressure_noise_pa(self) -> np.ndarray:
        """(6,) estimated white-noise level of each chamber's transducer [Pa]."""
        return noise_std(self.p)


def _error(where: Path, problem: str) -> DiagnosisInputError:
    return DiagnosisInputError(f"{where}: {problem}")


def from_run(run: Run) -> RunData:
    """Check ``run`` (module docstring) and put it on a uniform grid."""
    where = run.csv_path
    meta = run.meta
    if run.robot != ROBOT:
        raise _error(where, f"robot is {run.robot!r}; the diagnosis knows only {ROBOT!r}")
    t = run.t.astype(float)
    n = len(t)
    duration = float(t[-1] - t[0])
    if n < MIN_SAMPLES or duration < MIN_DURATION_S:
        raise _error(
            where,
            f"run too short: {n} samples over {duration:.3g} s; the diagnosis needs at least "
            f"{MIN_SAMPLES} samples and {MIN_DURATION_S:g} s",
        )
    steps = np.diff(t)
    dt = float(np.median(steps))
    grid_n = duration / dt + 1.0 if dt > 0 else float("inf")
    if grid_n > MAX_GRID_SAMPLES:  # before any resampling or window is built
        raise _error(
            where,
            f"{n} rows spanning {duration:.6g} s at a median spacing of {dt:.3g} s make a grid of {grid_n:.3g} samples, "
            f"above the diagnosis's limit of {MAX_GRID_SAMPLES} per run ({MAX_GRID_SAMPLES * dt:.4g} s at this rate): "
            "split or shorten the run",
        )
    rate = float(meta["sample_rate_hz"])
    if abs(1.0 / dt - rate) > RATE_TOL * rate:
        raise _error(
            where.with_suffix(".json"),
            f"sample_rate_hz is {rate:g} but the rows of {where.name} are {1.0 / dt:.6g} Hz apart (median spacing {dt:.6g} s)",
        )
    q, pa, pb, cur = run.q, run.pa, run.pb, run.i_ma
    ps = _fill_nan(t, run["ps"]) if run.has("ps") else None
    f = None
    if all(run.has(c) for c in ("fx", "fy", "fz")):
        cols = [_fill_nan(t, run[c]) for c in ("fx", "fy", "fz")]
        if all(c is not None for c in cols):
            f = np.column_stack(cols)
    resampled = bool(np.max(np.abs(steps - dt)) > JITTER_TOL * dt)
    if resampled:
        grid = t[0] + dt * np.arange(int(np.floor(duration / dt + 1e-9)) + 1)
        idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, n - 1)

        def lin(x: np.ndarray) -> np.ndarray:
            return np.column_stack([np.interp(grid, t, x[:, k]) for k in range(x.shape[1])])

        q, pa, pb, cur = lin(q), lin(pa), lin(pb), cur[idx]
        ps = None if ps is None else np.interp(grid, t, ps)
        f = None if f is None else lin(f)
        t = grid
    locked = meta["locked_joints"]
    for j in locked:
        span = float(np.ptp(q[:, j - 1]))
        if span > LOCKED_TOL_RAD:
            raise _error(
                where.with_suffix(".json"),
                f"locked_joints lists joint {j}, but q{j} in {where.name} moves by {span:.4g} rad",
            )
    if run.experiment in VALVE_EXPERIMENTS:
        test = meta["valve_test"]
        j, i_test = int(test["joint"]), float(test["current_ma"])
        if j not in locked:
            raise _error(where.with_suffix(".json"), f"valve_test is on joint {j}, which locked_joints does not list")
        near = np.abs(cur[:, j - 1] - i_test) <= 0.05 * abs(i_test) + 0.01
        if near.mean() < 0.5:
            raise _error(
                where.with_suffix(".json"),
                f"valve_test.current_ma is {i_test:+g} mA but i{j} in {where.name} holds it on only "
                f"{100 * near.mean():.0f} % of rows",
            )
    return RunData(
        path=where,
        meta=meta,
        t=t - t[0],
        q=np.ascontiguousarray(q),
        pa=np.ascontiguousarray(pa),
        pb=np.ascontiguousarray(pb),
        i=np.ascontiguousarray(cur),
        ps=ps,
        f=f,
        dt=dt,
        resampled=resampled,
    )


def load_run(path: str | Path) -> RunData:
    """Read and check one run; :class:`DiagnosisInputError` (or LogFormatError) names the file."""
    return from_run(read_run(Path(path)))


def load_zip(path: str | Path) -> list[RunData]:
    """Every run in a zip of CSV + JSON pairs (a dashboard recording as it downloads), read and
    checked as :func:`load_run` does; members are read as streams and counted against
    :data:`MAX_ZIP_MEMBERS` and :data:`MAX_ZIP_BYTES` before they can use the memory or disk
    they claim. Errors name ``ZIP:member``."""
    path = Path(path)
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise _error(path, f"not a readable zip of runs ({e})") from None
    with z, tempfile.TemporaryDirectory(prefix="lab-diagnose-zip-") as tmp:
        members = [m for m in z.infolist() if not m.is_dir()]
        if len(members) > MAX_ZIP_MEMBERS:
            raise _error(path, f"{len(members)} entries, more than the {MAX_ZIP_MEMBERS} a zip of runs may hold")
        names: dict[str, zipfile.ZipInfo] = {}
        for m in members:
            name = Path(m.filename).name
            if Path(name).suffix.lower() in (".csv", ".json") and not name.startswith("."):
                if name in names:
                    raise _error(path, f"two entries are named {name}")
                names[name] = m
        csvs = sorted(n for n in names if n.lower().endswith(".csv"))
        if not csvs:
            raise _error(path, "holds no .csv run")
        total = 0
        for name, m in names.items():
            with z.open(m) as src, open(Path(tmp) / name, "wb") as dst:
                while chunk := src.read(1 << 20):
                    total += len(chunk)
                    if total > MAX_ZIP_BYTES:
                        raise _error(path, f"unpacks to more than {MAX_ZIP_BYTES / 1e6:.0f} MB")
                    dst.write(chunk)
        runs = []
        for name in csvs:
            try:
                run = load_run(Path(tmp) / name)
            except LogFormatError as e:
                raise DiagnosisInputError(str(e).replace(str(Path(tmp)) + "/", f"{path}:")) from None
            run.label = f"{path.name}:{name}"
            runs.append(run)
        return runs


def load_inputs(paths) -> list[RunData]:
    """The runs of ``paths``: CSV runs (sidecars beside them) and zips of runs; checked
    together against :data:`MAX_BUNDLE_SAMPLES`."""
    runs: list[RunData] = []
    for p in map(Path, paths):
        runs.extend(load_zip(p) if p.suffix.lower() == ".zip" else [load_run(p)])
    total = sum(r.n for r in runs)
    if total > MAX_BUNDLE_SAMPLES:
        raise _error(
            Path(runs[0].name) if len(runs) == 1 else Path(f"{len(runs)} runs"),
            f"{total} samples together, above the diagnosis's limit of {MAX_BUNDLE_SAMPLES}: diagnose fewer or shorter runs",
        )
    return runs
