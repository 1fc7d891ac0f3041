"""``python -m lab identify-valve RUN.csv ... --out DIR [--gamma FIXED]``: valve.json and report.html."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lab.errors import IdentificationError, LogFormatError
from lab.identify.fit import identify
from lab.identify.report import write_outputs
from lab.identify.samples import not_a_valve_test
from lab.identify.surfaces import GAMMA_SEARCH
from lab.logs import VALVE_EXPERIMENTS, read_run


def _gamma_arg(text: str) -> float:
    try:
        g = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not GAMMA_SEARCH[0] <= g <= GAMMA_SEARCH[1]:
        raise argparse.ArgumentTypeError(f"{text}: gamma must be in [{GAMMA_SEARCH[0]:g}, {GAMMA_SEARCH[1]:g}]")
    return g


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``python -m lab identify-valve``."""
    parser.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN.csv", help="valve_fill / valve_exhaust runs (sidecars beside them)"
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="writes DIR/valve.json and DIR/report.html")
    parser.add_argument(
        "--gamma",
        type=_gamma_arg,
        default=None,
        metavar="FIXED",
        help=f"fix gamma of h(s) (default: fitted per joint in [{GAMMA_SEARCH[0]:g}, {GAMMA_SEARCH[1]:g}])",
    )


def run(args: argparse.Namespace) -> int:
    """Read the runs, identify, write DIR/valve.json and DIR/report.html.

    Returns 0; 2 (one ``error:`` line on stderr naming the file, nothing written) for a run that
    does not follow LOG_FORMAT.md or is not a usable valve test; 1 when DIR cannot be written.
    """
    runs = []
    for path in args.runs:
        try:
            r = read_run(path)
        except LogFormatError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if r.experiment not in VALVE_EXPERIMENTS:
            print(f"error: {not_a_valve_test(str(path), r.experiment)}", file=sys.stderr)
            return 2
        runs.append(r)
        vt = r.meta["valve_test"]
        test = f"joint {vt['joint']} chamber {vt['chamber']} at {vt['current_ma']:+.4f} mA"
        print(f"read {path}: {r.experiment} {test}, {r.n_samples} samples")
    mode = "gamma fitted per joint" if args.gamma is None else f"gamma fixed at {args.gamma:g}"
    print(f"fitting {len(runs)} run(s) ({mode}) ...")
    try:
        ident = identify(runs, gamma=args.gamma)
    except IdentificationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for jf in ident.joints.values():
        how = "fitted" if jf.gamma_fitted else "fixed"
        print(f"joint {jf.joint}: gamma {jf.gamma:.4f} ({how}), orifice area {jf.orifice_area_m2_per_ma:.4g} m^2/mA")
    for f in ident.paths:
        lin = "–" if f.area_linearity_pct is None else f"{f.area_linearity_pct:.1f} %"
        print(
            f"  {f.chamber} {f.direction:7s}: {len(f.currents_ma)} current(s), {f.n_samples} samples; misfit surfaces "
            f"{f.surface_rms_pct:.2f} %, orifice (linear A_e) {f.orifice_rms_pct:.1f} %, (A_e per current) "
            f"{f.orifice_per_current_rms_pct:.1f} %; A_e linearity {lin}"
        )
    for je in ident.validation.get("joints", {}).values():
        for ch, ce in je.items():
            for d, e in ce.items():
                if e["held_out_currents_ma"]:
                    print(
                        f"  {ch} {d:7s} held out (each current in turn, whole runs): "
                        f"surfaces {e['surfaces']['held_out_pct']:.2f} % "
                        f"(train {e['surfaces']['train_pct']:.2f} %), orifice (14) {e['orifice_14']['held_out_pct']:.1f} %, "
                        f"datasheet {e['datasheet_held_out_currents_pct']:.1f} %"
                    )
    for j, je in ident.uncertainty.get("joints", {}).items():
        g = je["gamma"]
        if not g.get("fixed"):
            print(f"joint {j}: gamma 95 % interval [{g['ci95'][0]:.4f}, {g['ci95'][1]:.4f}] ({je['method']})")
    for n in ident.notes:
        print(f"note: {n}")
    print("writing the report ...")
    try:
        valve, report = write_outputs(ident, args.out)
    except OSError as e:
        print(f"error: {args.out}: cannot write the outputs: {e.strerror or e}", file=sys.stderr)
        return 1
    print(f"wrote {valve} and {report}")
    return 0
