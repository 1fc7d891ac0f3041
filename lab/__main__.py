"""The command line: ``python -m lab simulate | reproduce | identify-valve | diagnose | real-data ...``."""

from __future__ import annotations

import argparse
import sys
import typing
from dataclasses import replace
from pathlib import Path

from lab import identify, reproduce
from lab.diagnosis import command as diagnosis_command
from lab.errors import LabError
from lab.params import load_params
from lab.realdata import command as realdata_command
from lab.sim.catalog import EXPERIMENTS, settings_fields
from lab.sim.effects import EFFECTS, parse_effect
from lab.sim.experiments import PLANTS, TORQUE_CONTROLLERS, PlantSettings
from lab.sim.motion_experiments import OUTER_LOOPS
from lab.sim.simulator import reporting_progress

BOOL_WORDS = {"true": True, "1": True, "yes": True, "on": True, "false": False, "0": False, "no": False, "off": False}

#: Named options of ``simulate`` that set one settings field: (option, field, type, metavar, help).
FIELD_OPTIONS = (
    ("--duration", "duration_s", float, "S", "simulated time in seconds (default: the experiment's)"),
    ("--controller", "controller", str, "NAME", f"torque loop: {' or '.join(TORQUE_CONTROLLERS)} (default nonlinear)"),
    ("--outer", "outer", str, "NAME", f"trajectory's outer loop: {' or '.join(OUTER_LOOPS)} (default slotine_li)"),
    ("--joint", "joint", int, "J", "joint 1..3 of torque_sine or of a valve test (default 1)"),
    ("--amplitude-nm", "amplitude_nm", float, "A", "torque_sine amplitude [N m] (default 10)"),
    ("--frequency-hz", "frequency_hz", float, "F", "torque_sine frequency [Hz] (default 1)"),
    ("--force-n", "force_n", float, "F", "hybrid_force normal force on the table [N] (default 50)"),
)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit status 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _convert(key: str, text: str, kind) -> object:
    kind = {"float": float, "int": int, "bool": bool, "str": str}.get(kind, kind)
    if kind is bool:
        if text.lower() not in BOOL_WORDS:
            raise ValueError(f"--set {key}={text}: expected true or false")
        return BOOL_WORDS[text.lower()]
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"--set {key}={text}: expected {kind.__name__}") from None


def apply_sets(pairs: list[str], *settings):
    """Apply KEY=VALUE pairs to whichever settings dataclass has the field; return new settings."""
    out = list(settings)
    for pair in pairs:
        key, eq, text = pair.partition("=")
        if not eq or not key:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE")
        for n, s in enumerate(out):
            kinds = settings_fields(type(s))
            if key in kinds:
                out[n] = replace(s, **{key: _convert(key, text, kinds[key])})
                break
        else:
            valid = sorted(k for s in out for k in settings_fields(type(s)))
            raise ValueError(f"--set {key}: unknown key; valid keys: {', '.join(valid)}")
    return out


def build_parser() -> argparse.ArgumentParser:
    names = sorted(EXPERIMENTS)
    parser = _Parser(
        prog="python -m lab",
        description="pneumatic-lab: simulate the Bobrow & McDonell pneumatic 3R arm.",
        epilog=(
            "simulate EXPERIMENT --out RUN.csv [--plant ideal|bench] [--duration S] [--controller NAME] [--outer NAME] "
            "[--joint J] [--amplitude-nm A] [--frequency-hz F] [--force-n F] [--seed N] [--set KEY=VALUE ...]: "
            f"experiments {', '.join(names)}; see 'python -m lab simulate --help' for every option and --set key."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    groups = [("plant", PlantSettings)] + [(n, EXPERIMENTS[n].settings) for n in names]
    keys = "; ".join(f"{name}: {', '.join(settings_fields(cls))}" for name, cls in groups)
    sim = sub.add_parser(
        "simulate",
        help="simulate an experiment and write a run (CSV + JSON sidecar, LOG_FORMAT.md)",
        description="Simulate one experiment of the arm and write a run in LOG_FORMAT.md: RUN.csv and RUN.json beside it.",
        epilog=f"Keys for --set, by group: {keys}.",
    )
    sim.add_argument("experiment", choices=names, metavar="EXPERIMENT", help="one of: %(choices)s")
    sim.add_argument(
        "--out", required=True, type=Path, metavar="RUN.csv", help="the run's CSV file; the sidecar RUN.json is written beside it"
    )
    sim.add_argument(
        "--plant",
        choices=sorted(PLANTS),
        default="bench",
        help="ideal: the controllers' own model; bench: 40 Hz spool, +-10 mA driver, seal friction (default bench)",
    )
    for option, field, kind, metavar, text in FIELD_OPTIONS:
        sim.add_argument(option, dest=field, type=kind, metavar=metavar, help=text)
    sim.add_argument(
        "--effect",
        action="append",
        default=[],
        metavar="NAME[:KEY=VALUE,...]",
        help=f"an unmodelled effect in the plant (repeatable): {', '.join(EFFECTS)}; e.g. friction:joints=2,coulomb_nm=1.5, "
        "leakage:joints=1,cross_coeff=1e-11, delay:delay_s=0.004; lists as 1+3",
    )
    sim.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the sensor noise (default 0)")
    sim.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting, e.g. --set frequency_hz=5 --set valve_dynamics=false (repeatable; keys below)",
    )
    sim.set_defaults(handler=lambda args: cmd_simulate(args, sim))
    commands = (
        (
            "reproduce",
            reproduce,
            "reproduce the paper's experiments E1-E4: results.json, figures, claims table",
            "Run E1-E4 of MODEL.md §6 and write DIR/results.json, DIR/claims.md and PNG figures.",
        ),
        (
            "identify-valve",
            identify,
            "fit the orifice law (14) and the surfaces (15)-(16) to valve_fill/valve_exhaust runs",
            "Identify the servovalve flow from valve test runs (DIAGNOSIS.md): DIR/valve.json and DIR/report.html.",
        ),
        (
            "real-data",
            realdata_command,
            "fit the lab's friction and leak laws to measured cylinders (../shared/data/evazillen)",
            "Seal friction (friction FILE... --holdout-bar P --out DIR) and chamber leakage (leakage FILE... --out DIR) "
            "identified on measured, single-acting cylinders with the plant's own laws.",
        ),
        (
            "diagnose",
            diagnosis_command,
            "where the runs depart from the nominal model, which unmodelled effect, how much the gap shrinks",
            "Sim-to-real diagnosis (DIAGNOSIS.md): DIR/diagnosis.json and DIR/report.html from LOG_FORMAT.md runs.",
        ),
    )
    for name, module, text, description in commands:  # each module brings add_arguments and run
        command = sub.add_parser(name, help=text, description=description)
        module.add_arguments(command)
        command.set_defaults(handler=module.run)
    return parser


def cmd_simulate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from lab.logs import write_run

    if args.out.suffix != ".csv":
        parser.error(f"--out {args.out}: the run file must end in .csv")
    if not args.out.parent.is_dir():
        parser.error(f"--out {args.out}: directory {args.out.parent} does not exist")
    experiment = EXPERIMENTS[args.experiment]
    settings = experiment.settings()
    fields = settings_fields(experiment.settings)
    for option, field, *_ in FIELD_OPTIONS:
        value = getattr(args, field)
        if value is None:
            continue
        if field not in fields:
            users = sorted(n for n, e in EXPERIMENTS.items() if field in settings_fields(e.settings))
            parser.error(f"{option} applies to {', '.join(users)}, not {args.experiment}")
        try:
            settings = replace(settings, **{field: value})
        except ValueError as e:
            parser.error(f"{option}: {e}")
    try:
        plant, settings = apply_sets(args.set, PLANTS[args.plant], settings)
        specs = tuple(args.effect)
        for spec in specs:
            parse_effect(spec, load_params())  # a bad spec is a usage error, before anything runs
        plant = replace(plant, effects=plant.effects + specs)
    except ValueError as e:
        parser.error(str(e))
    try:
        with reporting_progress():
            result, meta = experiment.run(settings, plant, args.seed)
    except ValueError as e:
        parser.error(str(e))
    write_run(args.out, result.columns, meta)
    n = len(result.columns["t"])
    sidecar = args.out.with_suffix(".json")
    print(f"wrote {args.out} and {sidecar}: {n} samples at {plant.rate_hz:g} Hz, {result.n_substeps} RK4 steps per tick")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except LabError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
