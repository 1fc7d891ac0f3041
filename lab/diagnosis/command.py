"""``python -m lab diagnose RUN.csv [MORE.csv ...] --out DIR`` (DIAGNOSIS.md).

Progress goes to stderr as it works, a short summary to stdout. ``--known EFFECT[:k=v,...]``
(repeatable) names effects the baseline model already has. Exit status 0; 2 with one line
``error: FILE: problem`` on stderr for a run that does not follow LOG_FORMAT.md or
contradicts its sidecar, or ``error: --known SPEC: problem`` (nothing is written); 1 when
DIR cannot be written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lab.diagnosis.model import KnownEffectError
from lab.errors import LogFormatError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``python -m lab diagnose``."""
    parser.add_argument(
        "runs",
        nargs="+",
        type=Path,
        metavar="RUN.csv",
        help="runs in LOG_FORMAT.md (sidecars beside them), or zips of runs as the dashboard records them",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="writes DIR/diagnosis.json and DIR/report.html")
    parser.add_argument(
        "--known",
        action="append",
        default=[],
        metavar="EFFECT[:key=value,...]",
        help="an effect the baseline model already has, as simulate --effect takes it (repeatable), "
        "e.g. --known valve_dynamics --known friction for the bench plant; also driver_limit:current_limit_ma=X",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def summary_lines(result: dict) -> list[str]:
    v = result["verdict"]
    gap = result["gap"]
    known = result["nominal"]["known"]
    lines = [f"baseline: {result['nominal']['model']}" + (f" ({', '.join(k['effect'] for k in known)})" if known else "")]
    lines.append(f"gap (held-out, {result['validation']}): total {gap['total']:.4g}")
    subs = ", ".join(f"{k} {x:.3g}" for k, x in gap["by_subsystem"].items() if x is not None)
    lines.append(f"  by subsystem: {subs}")
    w = result["where"]
    if w["subsystem"] is None or w.get("note"):
        lines.append(f"  where: {w.get('note', 'nowhere beyond the sensor noise')}")
    else:
        lines.append(f"  where: {w['subsystem']} on joint(s) {w['joints']}, band {w['band_hz']} Hz, {w['condition']}")
    for c in result["candidates"][:4]:
        mark = "significant" if c["significant"] else "not significant"
        lines.append(f"  {c['effect']:22s} joints {c['joints']}: shrink {c['shrink']:.2f} ({mark})")
    if v["effect"] == "none":
        lines.append("verdict: none (the runs agree with the baseline model within the sensor noise)")
    else:
        chosen = ", ".join(f"{e['effect']} on joint(s) {e['joints']}" for e in v["effects"])
        lines.append(f"verdict: {chosen}; the gap shrinks by {100 * v['shrink']:.0f} %")
    for e in v.get("not_exercised", []):
        lines.append(f"  not exercised: {e['effect']} ({e['reason']})")
    for e in v.get("too_small", []):
        lines.append(f"  too small to matter: {e['effect']} on joint(s) {e['joints']} ({e['reason']})")
    return lines


def run(args: argparse.Namespace) -> int:
    """Diagnose ``args.runs`` into ``args.out``; see the module docstring for the exit status."""
    from lab.diagnosis.core import diagnose

    if args.out.exists() and not args.out.is_dir():
        print(f"error: {args.out}: exists and is not a directory", file=sys.stderr)
        return 1
    start = time.monotonic()

    def progress(msg: str) -> None:
        if not getattr(args, "quiet", False):
            print(f"[{time.monotonic() - start:5.1f} s] {msg}", file=sys.stderr, flush=True)

    try:
        result = diagnose(args.runs, out_dir=args.out, progress=progress, known=args.known)
    except (LogFormatError, KnownEffectError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {args.out}: cannot write the outputs: {e.strerror or e}", file=sys.stderr)
        return 1
    for line in summary_lines(result):
        print(line)
    print(f"wrote {args.out / 'diagnosis.json'} and {args.out / 'report.html'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """A stand-alone entry point (the project's CLI wires :func:`add_arguments` and :func:`run`)."""
    parser = argparse.ArgumentParser(prog="python -m lab diagnose", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
