"""``python -m lab real-data friction | leakage``: the lab's friction and leak laws on measured cylinders.

::

    real-data friction FILE... --holdout-bar P --out DIR [--bore-mm D]
    real-data leakage  FILE... --out DIR [--baseline NAME] [--volume-cm3 V] [--polytropic-n N]

``friction`` reads friction runs ``<seal>_<p>bar.csv`` (any seal names; several seals at once),
fits every model of :mod:`lab.realdata.friction_fit` per seal on the pressures but ``P``, predicts
``P`` and writes ``DIR/friction.json`` and ``DIR/friction.html``. ``leakage`` reads closed-chamber
runs, fits the leak laws of :mod:`lab.realdata.leakage_fit` on the first half of each and writes
``DIR/leakage.json`` and ``DIR/leakage.html``.

Exit status: 0; 2 with one ``error:`` line on stderr naming the file (and row and column) and
nothing written, for a file that does not follow SOURCE.md or data that cannot be fitted; 1 when
DIR cannot be written.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
from pathlib import Path

from lab.params import load_params
from lab.realdata import friction_fit as ff
from lab.realdata import leakage_fit as lf
from lab.realdata import report
from lab.realdata.readers import RealDataError, bore_from_name, read_chamber_run, read_friction_run, resample


def _positive(what: str, hi: float = math.inf):
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (0.0 < x < hi) or not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{text}: {what} must be positive" + (f" and below {hi:g}" if hi < math.inf else ""))
        return x

    return parse


def _polytropic(text: str) -> float:
    try:
        n = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 1.0 <= n <= 1.4:
        raise argparse.ArgumentTypeError(f"{text}: the polytropic exponent must be in [1, 1.4] (1 isothermal, 1.4 adiabatic)")
    return n


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The subcommands ``friction`` and ``leakage`` of ``python -m lab real-data``."""
    sub = parser.add_subparsers(dest="real_data_command", required=True, metavar="{friction,leakage}", parser_class=type(parser))
    fr = sub.add_parser(
        "friction",
        help="fit the seal friction laws on all pressures but one and predict the held-out one",
        description="Seal friction of measured cylinders (shared/data/evazillen/friction): every friction model "
        "of MODEL.md §7.1 plus the effective area, fitted on all pressures but --holdout-bar, ranked by the "
        "held-out RMS force error. Writes DIR/friction.json and DIR/friction.html.",
    )
    fr.add_argument("files", nargs="+", type=Path, metavar="FILE", help="friction runs <seal>_<p>bar.csv (tab-separated)")
    fr.add_argument(
        "--holdout-bar",
        required=True,
        type=_positive("the held-out pressure"),
        metavar="P",
        help="the gauge pressure (as in the file names) to hold out and predict",
    )
    fr.add_argument("--out", required=True, type=Path, metavar="DIR", help="writes DIR/friction.json and DIR/friction.html")
    fr.add_argument(
        "--bore-mm",
        type=_positive("the bore", 1000.0),
        default=None,
        metavar="D",
        help="nominal bore of every seal given [mm] (default: SOURCE.md's, or a <D>mm in the name; "
        "the effective area is fitted either way)",
    )
    lk = sub.add_parser(
        "leakage",
        help="fit the leak laws on the first half of each closed-chamber run and predict the second",
        description="Leakage of measured closed chambers (shared/data/evazillen/air_chamber): the linear, laminar "
        "and orifice laws of MODEL.md §7.6, fitted on the first half of each decay, ranked by the error on the "
        "second. Writes DIR/leakage.json and DIR/leakage.html.",
    )
    lk.add_argument("files", nargs="+", type=Path, metavar="FILE", help="chamber runs <material>.csv (semicolon-separated)")
    lk.add_argument("--out", required=True, type=Path, metavar="DIR", help="writes DIR/leakage.json and DIR/leakage.html")
    lk.add_argument(
        "--baseline",
        default=lf.BASELINE_NAME,
        metavar="NAME",
        help=f"the chamber the coefficients are compared with (default {lf.BASELINE_NAME})",
    )
    lk.add_argument(
        "--volume-cm3",
        type=_positive("the chamber volume"),
        default=None,
        metavar="V",
        help="the chambers' volume [cm^3], to turn C/V into C (default: unknown, C/V only)",
    )
    lk.add_argument(
        "--polytropic-n",
        type=_polytropic,
        default=1.0,
        metavar="N",
        help="exponent of the chamber air, dp/dt = -(n R T/V) mdot (default 1, isothermal)",
    )


def _error(e: Exception) -> int:
    print(f"error: {e}", file=sys.stderr)
    return 2


def _unique(paths: list[Path]) -> list[Path]:
    seen, out = set(), []
    for p in paths:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def _duplicates(paths: list[Path]) -> list[str]:
    """Notes for files with the same bytes as an earlier one (upstream, Circle_1bar.csv is O-ring_1bar.csv)."""
    seen: dict[str, Path] = {}
    notes = []
    for p in paths:
        try:
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        except OSError:
            continue  # the reader reports it
        if digest in seen:
            notes.append(f"{p} has the same bytes as {seen[digest]}: the same measurement under two names?")
        else:
            seen[digest] = p
    return notes


def run_friction(args: argparse.Namespace) -> int:
    params = load_params()
    by_seal: dict[str, list] = {}
    paths = _unique(args.files)
    try:
        for path in paths:
            r = read_friction_run(path)
            rs = resample(r)
            by_seal.setdefault(r.seal, []).append(rs)
            print(
                f"read {path}: seal {r.seal}, {r.nominal_bar:g} bar, {r.n_samples} rows -> {rs.n_samples} samples "
                f"at {rs.dt_s * 1e3:g} ms in {len(rs.segments)} segment(s)"
            )
        notes = _duplicates(paths)
        analyses, skipped = [], {}
        for seal, runs in by_seal.items():
            if args.bore_mm is not None:
                bore, source = args.bore_mm, "--bore-mm"
            else:
                bore = bore_from_name(seal)
                source = "SOURCE.md / the file name" if bore is not None else "unknown: the effective area alone is fitted"
            print(f"fitting {seal}: {len(ff.MODELS)} models, {len(runs)} runs, holding out {args.holdout_bar:g} bar ...")
            runs = sorted(runs, key=lambda r: r.run.nominal_bar)
            try:
                analyses.append(ff.analyse_seal(seal, runs, args.holdout_bar, bore, source))
            except ff.SealSkipped as e:
                skipped[seal] = str(e)
        if not analyses:
            raise next(ff.SealSkipped(m) for m in skipped.values())
    except RealDataError as e:
        return _error(e)
    for why in skipped.values():
        print(f"note: skipped {why}")
    for n in notes:
        print(f"note: {n}")
    for a in analyses:
        print(report.seal_summary(a))
        print("  held-out RMS [N]: " + ", ".join(f"{n} {a.fits[n].holdout_rms_n:.3f}" for n in a.ranking))
        for n in a.notes:
            print(f"  note: {n}")
        for w in a.warnings:
            print(f"warning: {a.seal}: {w}", file=sys.stderr)
    doc = report.friction_document(analyses, params)
    doc["skipped"] = skipped
    doc["notes"] = notes
    text = report.friction_html(analyses, doc)
    return _write(args.out, {"friction.json": report.render_json(doc), "friction.html": text})


def _write(out: Path, files: dict[str, str]) -> int:
    """Write the outputs into ``out`` (all or none); the exit status."""
    try:
        paths = report.write_outputs(out, files)
    except OSError as e:
        print(f"error: {out}: cannot write the outputs: {e.strerror or e}", file=sys.stderr)
        return 1
    print(f"wrote {' and '.join(map(str, paths))}")
    return 0


def run_leakage(args: argparse.Namespace) -> int:
    params = load_params()
    analyses = []
    try:
        for path in _unique(args.files):
            r = read_chamber_run(path)
            print(f"read {path}: {r.material}, {r.n_samples} rows over {r.t_s[-1] - r.t_s[0]:.1f} s")
            analyses.append(lf.analyse_chamber(r, params, args.polytropic_n))
    except RealDataError as e:
        return _error(e)
    names = [a.material for a in analyses]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        return _error(RealDataError(f"two chamber runs are named {dup!r}: give each material once"))
    base = lf.find_baseline(analyses, args.baseline)
    if base is None:
        print(f"note: no chamber named {args.baseline!r} among the files: no ratios")
    for a in analyses:
        print(report.chamber_summary(a, base))
        for n in a.notes:
            print(f"  note: {n}")
    volume = None if args.volume_cm3 is None else args.volume_cm3 * 1e-6
    doc = report.leakage_document(analyses, args.baseline, params, volume)
    text = report.leakage_html(analyses, doc, params)
    return _write(args.out, {"leakage.json": report.render_json(doc), "leakage.html": text})


def run(args: argparse.Namespace) -> int:
    """Run ``real-data friction`` or ``real-data leakage`` (module docstring); return the exit status."""
    if args.real_data_command == "friction":
        return run_friction(args)
    return run_leakage(args)
