"""Tests of lab.realdata's readers and of the leakage fits, on the shipped measurements of
shared/data/evazillen (SOURCE.md there) and on synthetic files written in the same formats.

The friction fits on the shipped files are in test_realdata_friction.py. The command line is run
in-process through a small argparse parser holding ``lab.realdata.add_arguments``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from lab import realdata
from lab.params import load_params
from lab.realdata import leakage_fit as lf
from lab.realdata.friction_fit import SealLaw
from lab.realdata.readers import (
    CHAMBER_COLUMNS,
    FRICTION_COLUMNS,
    RealDataError,
    bore_from_name,
    parse_friction_name,
    parse_thousands_ms,
    read_chamber_run,
    read_friction_run,
    resample,
)
from lab.sim.effects.base import Signals
from lab.sim.effects.leakage import LEAK_LAWS, Leakage, leak_mass_flow_kg_s

DATA = Path(__file__).resolve().parents[2] / "shared/data/evazillen"
FRICTION_FILES = sorted((DATA / "friction").glob("*.csv"))
CHAMBER_FILES = sorted((DATA / "air_chamber").glob("*.csv"))
SHIPPED_SEALS = {"O-ring": 25.0, "X-ring257": 25.7, "NAP310": 25.0}
PARAMS = load_params()
AIR = PARAMS.air


def need_data() -> None:
    if len(FRICTION_FILES) != 12 or len(CHAMBER_FILES) != 7:
        pytest.skip(f"the shipped measurements are not in {DATA} (expected beside the repository in shared/data)")


def cli(*argv) -> tuple[int, str, str]:
    """``python -m lab real-data ARGV`` in-process: (exit status, stdout, stderr)."""
    parser = argparse.ArgumentParser(prog="python -m lab real-data")
    realdata.add_arguments(parser)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = realdata.run(parser.parse_args([str(a) for a in argv]))
    return rc, out.getvalue(), err.getvalue()


def assert_one_line_error(rc: int, err: str, *fragments: str) -> None:
    assert rc == 2
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    for f in fragments:
        assert f in lines[0], (f, lines[0])


# ------------------------------------------------------------------------ synthetic files


def fmt_ms(t_ms: float) -> str:
    """SOURCE.md's chamber time: thousands and the three decimals separated by "." (1003 ms = 1.003.000)."""
    us = int(round(t_ms * 1000))
    return f"{us // 1000:,}".replace(",", ".") + f".{us % 1000:03d}"


def friction_text(
    law: SealLaw, bar: float, seed: int = 0, cycles: int = 4, eol: str = "\r\n", moving: bool = True, speeds=(6e-3, 13e-3)
) -> str:
    """A friction run in SOURCE.md's format from a known seal: rod pushed in at 6 mm/s, pulled out at 13 mm/s
    (``speeds``)."""
    rng = np.random.default_rng(seed)
    stroke, (v_in, v_out) = 0.03, speeds
    t_in, t_out = stroke / v_in, stroke / v_out
    n = int(cycles * (t_in + t_out) / 0.01)
    t = 0.01 * np.arange(n) + rng.uniform(0.0, 0.002, n)
    phase = t % (t_in + t_out)
    x = np.where(phase < t_in, v_in * phase, stroke - v_out * (phase - t_in)) if moving else np.full(n, 0.01)
    v = np.where(phase < t_in, v_in, -v_out) if moving else np.zeros(n)
    p = bar * 1e5 * (1.0 + 0.005 * np.sin(2 * math.pi * phase / (t_in + t_out))) + 200.0 * rng.standard_normal(n)
    f = law.force_n(v, p) + 0.05 * rng.standard_normal(n)
    rows = [
        f"{1e3 * a:.3f}\t{3.4 + 30 * b:.3f}\t{c / 2e5:.3f}\t{d / 48:.3f}\t{1e3 * b:.3f}\t{c / 1e5:.3f}\t{d:.3f}"
        for a, b, c, d in zip(t, x, p, f)
    ]
    return eol.join(rows)


def chamber_text(law: str, kappa: float, p0_gauge: float, plateau_s: float = 3.0, duration_s: float = 120.0, seed=0) -> str:
    """A closed-chamber run in SOURCE.md's format, simulated with the fitted model's own integrator."""
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(int(duration_s / 0.1))
    decay = t >= plateau_s
    p = np.full_like(t, p0_gauge + AIR.p_atm_pa)
    p[decay] = lf.simulate(law, kappa, p0_gauge + AIR.p_atm_pa, t[decay], AIR)
    gauge_bar = np.round((p - AIR.p_atm_pa) / 1e5 + 0.0005 * rng.standard_normal(len(t)), 3)
    return "\r\n".join(f"{fmt_ms(1e3 * a)};{g / 2:.3f};{g:.3f}" for a, g in zip(t, gauge_bar)) + "\r\n"


LAW = SealLaw(
    area_m2=5.0e-4,
    coulomb_n=2.0,
    static_n=2.0,
    stribeck_m_s=7e-3,
    viscous_n_s_m=0.0,
    smoothing_m_s=1e-3,
    load_coeff=0.02,
)


# -------------------------------------------------------------------------- the readers


def test_time_with_thousands_separators():
    assert parse_thousands_ms("0.000") == 0.0
    assert parse_thousands_ms("100.000") == 100.0
    assert parse_thousands_ms("1.003.000") == 1003.0
    assert parse_thousands_ms("151.303.000") == 151303.0
    assert parse_thousands_ms("1.003.500") == 1003.5
    for bad in ("1003", "1.03.000", "1.003.00", "1,003.000", "", " 1.000", "-1.000"):
        assert parse_thousands_ms(bad) is None, bad
    assert fmt_ms(1003.0) == "1.003.000" and fmt_ms(0.0) == "0.000" and fmt_ms(151303.0) == "151.303.000"


@pytest.mark.parametrize(
    ("name", "seal", "bar", "bore"),
    [
        ("O-ring_1bar.csv", "O-ring", 1.0, 25.0),
        ("X-ring257_7bar.csv", "X-ring257", 7.0, 25.7),
        ("NAP310_5bar.csv", "NAP310", 5.0, 25.0),
        # the repository's other seals (not shipped): unknown names, non-circular bores
        ("PK_5bar.csv", "PK", 5.0, None),
        ("KDN_1bar.csv", "KDN", 1.0, None),
        ("NAPN_3bar.csv", "NAPN", 3.0, None),
        ("Kidney_lc_3bar.csv", "Kidney_lc", 3.0, None),
        ("Stadium_lc_2bar.csv", "Stadium_lc", 2.0, None),
        ("21 06 30 15 57 18 kidney_lageclearance_7bar.csv", "21 06 30 15 57 18 kidney_lageclearance", 7.0, None),
        ("21 06 11 09 29 50 T3_25.7mm_X_1bar.csv", "21 06 11 09 29 50 T3_25.7mm_X", 1.0, 25.7),
        ("Circle_4bar.csv", "Circle", 4.0, None),
        ("Stadium_5b.csv", "Stadium", 5.0, None),
        ("Kidney_2bar_tweederun.csv", "Kidney", 2.0, None),  # a second run at 2 bar
        ("3_O-ring257_7bar.csv", "3_O-ring257", 7.0, None),  # repeatability runs
    ],
)
def test_friction_file_names(name, seal, bar, bore):
    assert parse_friction_name(name) == (seal, bar)
    assert bore_from_name(seal) == bore


@pytest.mark.parametrize("name", ["O-ring.csv", "seal_bar.csv", "3bar.csv", "O-ring_3.csv"])
def test_friction_file_name_without_pressure(name):
    with pytest.raises(RealDataError, match=r"does not end in _<pressure>bar"):
        parse_friction_name(name)


@pytest.mark.parametrize("path", FRICTION_FILES, ids=lambda p: p.name)
def test_reads_every_shipped_friction_run(path):
    need_data()
    run = read_friction_run(path)
    seal, bar = parse_friction_name(path)
    assert run.seal == seal in SHIPPED_SEALS and run.nominal_bar == bar in (1.0, 3.0, 5.0, 7.0)
    raw = np.loadtxt(path, delimiter="\t")
    assert raw.shape == (run.n_samples, len(FRICTION_COLUMNS))
    np.testing.assert_allclose(run.t_s, raw[:, 0] / 1e3)
    np.testing.assert_allclose(run.position_m, raw[:, 4] / 1e3)
    np.testing.assert_allclose(run.gauge_pa, raw[:, 5] * 1e5)
    np.testing.assert_allclose(run.force_n, raw[:, 6])
    assert abs(np.median(run.gauge_pa) / 1e5 - bar) < 0.1  # held by the regulator
    assert 0.035 < np.ptp(run.position_m) < 0.045  # the stroke, ~37 mm
    area = np.pi * (SHIPPED_SEALS[seal] * 1e-3) ** 2 / 4
    assert abs(np.median(run.force_n / (area * run.gauge_pa)) - 1.0) < 0.1  # force ~ p A

    rs = resample(run)
    assert rs.dt_s == pytest.approx(0.01)
    assert rs.window == 11
    for seg in rs.segments:
        assert np.allclose(np.diff(seg.t_s), rs.dt_s)
        assert len(seg.t_s) >= rs.window + 2
    assert rs.n_samples > 0.95 * run.n_samples
    v = rs.velocity_m_s
    assert 3e-3 < np.median(v[v > 1e-3]) < 15e-3 and -16e-3 < np.median(v[v < -1e-3]) < -8e-3  # SOURCE.md: 5-15 mm/s


def test_resampling_cuts_at_logger_gaps():
    need_data()
    run = read_friction_run(DATA / "friction/O-ring_3bar.csv")  # a 2.66 s stall after row 12
    rs = resample(run)
    assert rs.n_gaps >= 2 and rs.n_dropped == 12  # the 12 rows before the stall are too few for the window
    for a, b in zip(rs.segments[:-1], rs.segments[1:]):
        assert b.t_s[0] - a.t_s[-1] > 5 * rs.dt_s


def test_velocity_of_a_ramp_is_exact(tmp_path):
    law = SealLaw(5e-4, 1.0, 1.0, 7e-3, 0.0, 1e-3, 0.0)
    path = tmp_path / "ramp_3bar.csv"
    path.write_text(friction_text(law, 3.0))
    rs = resample(read_friction_run(path))
    v = rs.velocity_m_s
    # away from the reversals the quadratic Savitzky-Golay slope of a straight line is its slope
    inside = np.abs(np.diff(v, prepend=v[0])) < 1e-6
    assert np.mean(np.isclose(v[inside & (v > 0)], 6e-3, rtol=0.02)) > 0.95
    assert np.mean(np.isclose(v[inside & (v < 0)], -13e-3, rtol=0.02)) > 0.95


@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r"])
@pytest.mark.parametrize("final", [True, False])
def test_line_ends(tmp_path, eol, final):
    text = friction_text(LAW, 3.0, eol=eol, cycles=1) + (eol if final else "")
    path = tmp_path / "s_3bar.csv"
    path.write_text(text, newline="")
    reference = tmp_path / "r_3bar.csv"
    reference.write_text(friction_text(LAW, 3.0, cycles=1), newline="")
    a, b = read_friction_run(path), read_friction_run(reference)
    assert a.n_samples == b.n_samples
    np.testing.assert_array_equal(a.force_n, b.force_n)


@pytest.mark.parametrize("path", CHAMBER_FILES, ids=lambda p: p.name)
def test_reads_every_shipped_chamber_run(path):
    need_data()
    run = read_chamber_run(path)
    assert run.material == path.stem
    lines = path.read_text().splitlines()
    assert run.n_samples == len(lines)
    fields = [line.split(";") for line in lines]
    assert all(len(f) == len(CHAMBER_COLUMNS) for f in fields)
    np.testing.assert_allclose(run.gauge_pa, [float(f[2]) * 1e5 for f in fields])
    assert run.t_s[0] == 0.0
    assert 140.0 < run.t_s[-1] < 152.0  # "left for about 150 s"
    assert np.median(np.diff(run.t_s)) == pytest.approx(0.1, abs=1e-3)  # 0.1 s sampling
    assert 7.2e5 < run.gauge_pa[0] < 7.9e5  # "filled to about 7.5 bar gauge"


def test_aluminium_time_column_parsed_with_separators():
    need_data()
    run = read_chamber_run(DATA / "air_chamber/Aluminium.csv")
    assert run.t_s[-1] == pytest.approx(151.303)  # the last row is 151.303.000
    assert run.t_s[3] == pytest.approx(0.301)


# ---------------------------------------------------------------------- malformed files


def mutate(text: str, row: int, col: int | None = None, value: str | None = None, sep: str = "\t") -> str:
    lines = text.split("\r\n")
    if col is None:
        lines[row - 1] = value if value is not None else lines[row - 1]
    else:
        fields = lines[row - 1].split(sep)
        fields[col - 1] = value
        lines[row - 1] = sep.join(fields)
    return "\r\n".join(lines)


def _friction_cases():
    good = friction_text(LAW, 3.0, cycles=1)
    lines = good.split("\r\n")
    t6 = lines[5].split("\t")[0]
    return [
        ("field", mutate(good, 5, 6, "abc"), ["row 5, column 6 (gauge_bar)", "'abc' is not a decimal number"]),
        ("comma", mutate(good, 8, 5, "1,5"), ["row 8, column 5 (position_mm)", "'1,5' is not a decimal number"]),
        ("nan", mutate(good, 2, 7, "nan"), ["row 2, column 7 (force_n)", "'nan' is not allowed"]),
        ("empty field", mutate(good, 4, 7, ""), ["row 4, column 7 (force_n): empty field"]),
        ("short", mutate(good, 3, None, "\t".join(lines[2].split("\t")[:6])), ["row 3: 6 tab-separated fields", "has 7"]),
        ("empty line", "\r\n".join(lines[:3] + [""] + lines[3:]), ["row 4: empty line"]),
        ("comment", "# time\tlaser\r\n" + good, ["row 1: comment lines are not allowed"]),
        ("time", mutate(good, 7, 1, t6), ["row 7, column 1 (time_ms)", "strictly increasing"]),
        ("gauge", mutate(good, 9, 6, "250.000"), ["row 9, column 6 (gauge_bar)", "250 is not a gauge pressure in bar"]),
        ("semicolons", good.replace("\t", ";"), ["row 1: 1 tab-separated field", "semicolons", "real-data leakage"]),
        ("empty", "", ["empty file"]),
        ("one row", lines[0], ["1 row; a friction run needs at least 2"]),
    ]


@pytest.mark.parametrize(("case", "text", "fragments"), _friction_cases(), ids=[c[0] for c in _friction_cases()])
def test_malformed_friction_file_one_line_exit_2_nothing_written(tmp_path, case, text, fragments):
    good = [tmp_path / f"S_{b}bar.csv" for b in (1, 5)]
    for p, b in zip(good, (1, 5)):
        p.write_text(friction_text(LAW, b, cycles=1), newline="")
    bad = tmp_path / "S_3bar.csv"
    bad.write_text(text, newline="")
    with pytest.raises(RealDataError) as e:
        read_friction_run(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)
    out = tmp_path / "out"
    rc, _, err = cli("friction", *good, bad, "--holdout-bar", 5, "--out", out)
    assert_one_line_error(rc, err, str(bad), *fragments)
    assert not out.exists()


def test_friction_file_not_text_or_missing_or_badly_named(tmp_path):
    out = tmp_path / "out"
    binary = tmp_path / "B_3bar.csv"
    binary.write_bytes(friction_text(LAW, 3.0, cycles=1).encode() + b"\r\n\xff\xfe")
    rc, _, err = cli("friction", binary, "--holdout-bar", 3, "--out", out)
    assert_one_line_error(rc, err, str(binary), "not text (byte 0xff)")
    rc, _, err = cli("friction", tmp_path / "none_3bar.csv", "--holdout-bar", 3, "--out", out)
    assert_one_line_error(rc, err, "none_3bar.csv: file not found")
    named = tmp_path / "O-ring.csv"
    named.write_text(friction_text(LAW, 3.0, cycles=1))
    rc, _, err = cli("friction", named, "--holdout-bar", 3, "--out", out)
    assert_one_line_error(rc, err, str(named), "does not end in _<pressure>bar")
    assert not out.exists()


def test_friction_run_without_motion_is_rejected(tmp_path):
    files = []
    for b in (1, 3, 5):
        p = tmp_path / f"S_{b}bar.csv"
        p.write_text(friction_text(LAW, b, cycles=1, moving=b != 3))
        files.append(p)
    out = tmp_path / "out"
    rc, _, err = cli("friction", *files, "--holdout-bar", 5, "--out", out)
    assert_one_line_error(rc, err, str(files[1]), "column 5 (position_mm)", "slides in during only 0.0%")
    assert not out.exists()


def _chamber_cases():
    good = chamber_text("linear", 1e-7, 7e5, duration_s=20.0)
    lines = good.split("\r\n")
    return [
        (
            "plain ms",
            mutate(good, 2, 1, "100", sep=";"),
            ["row 2, column 1 (time_ms)", "'100' is not a time in ms written as d.ddd.ddd"],
        ),
        ("bad group", mutate(good, 3, 1, "1.03.000", sep=";"), ["row 3, column 1 (time_ms)", "'1.03.000'"]),
        ("decimal comma", mutate(good, 4, 3, "7,5", sep=";"), ["row 4, column 3 (gauge_bar)", "'7,5' is not a decimal number"]),
        ("fields", mutate(good, 3, None, ";".join(lines[2].split(";")[:2])), ["row 3: 2 semicolon-separated fields", "has 3"]),
        ("time", mutate(good, 5, 1, lines[2].split(";")[0], sep=";"), ["row 5, column 1 (time_ms)", "strictly increasing"]),
        ("gauge", mutate(good, 6, 3, "-5.000", sep=";"), ["row 6, column 3 (gauge_bar)", "-5 is not a gauge pressure"]),
        ("tabs", good.replace(";", "\t"), ["row 1: 1 semicolon-separated field", "tabs", "real-data friction"]),
        ("empty line", "\r\n".join(lines[:2] + [""] + lines[2:]), ["row 3: empty line"]),
        ("too short", "\r\n".join(lines[:15]), ["each half needs 10"]),
    ]


@pytest.mark.parametrize(("case", "text", "fragments"), _chamber_cases(), ids=[c[0] for c in _chamber_cases()])
def test_malformed_chamber_file_one_line_exit_2_nothing_written(tmp_path, case, text, fragments):
    good = tmp_path / "Aluminium.csv"
    good.write_text(chamber_text("linear", 1e-8, 7e5), newline="")
    bad = tmp_path / "Bad.csv"
    bad.write_text(text, newline="")
    out = tmp_path / "out"
    rc, _, err = cli("leakage", good, bad, "--out", out)
    assert_one_line_error(rc, err, str(bad), *fragments)
    assert not out.exists()


# ------------------------------------------------------------------------------ leakage


def test_the_leak_model_is_the_plants_leakage_effect():
    """dp/dt of the fit with n = k equals the adiabatic chamber's (k-1)/V u with the plant's Leakage flows."""
    k, v = AIR.k, 3.7e-4
    for law, c in (("linear", 5e-12), ("laminar", 1e-17), ("orifice", 1e-9)):
        eff = Leakage(joints=(1,), cross_coeff=0.0, atm_coeff=c, law=law).bind(PARAMS)
        sig = Signals()
        sig.pa[0], sig.pb[0] = 6e5, AIR.p_atm_pa
        eff.flows(sig, [], [])
        dp_plant = (k - 1.0) / v * sig.u_a[0]
        # (k - 1) cp = k R up to the rounding of the parameter file's cp (1005 against 1004.5)
        assert lf.pressure_rate_pa_s(law, c / v, 6e5, AIR, n=k) == pytest.approx(dp_plant, rel=1e-3)
        assert lf.unit_flow_kg_s(law, np.array([6e5]), AIR)[0] * c == pytest.approx(
            leak_mass_flow_kg_s(law, c, 6e5, AIR.p_atm_pa, AIR), rel=1e-12
        )


@pytest.mark.parametrize(("law", "kappa"), [("linear", 2e-7), ("laminar", 2.5e-13), ("orifice", 8e-5)])
def test_synthetic_chamber_recovers_its_law(tmp_path, law, kappa):
    path = tmp_path / f"{law}.csv"
    path.write_text(chamber_text(law, kappa, 7.5e5, duration_s=90.0), newline="")
    a = lf.analyse_chamber(read_chamber_run(path), PARAMS)
    assert a.ranking[0] == law
    assert a.distinguishable()
    assert a.fits[law].kappa == pytest.approx(kappa, rel=0.03)
    lo, hi = a.fits[law].kappa_ci95  # the true coefficient inside its 95 % interval, the interval narrow
    assert lo < kappa < hi and hi / lo < 1.1
    for f in a.fits.values():  # every law's coefficient and initial pressure get an interval
        assert f.kappa_ci95[0] < f.kappa < f.kappa_ci95[1]
        assert f.p0_ci95_pa[0] < f.p0_pa < f.p0_ci95_pa[1]
    assert 2.5 < a.t_s[a.start] <= 3.0  # the 3 s plateau is dropped
    assert a.best.holdout_rms_pa < 300.0  # ~ the 50 Pa noise and the 100 Pa rounding
    assert min(f.holdout_rms_pa for n, f in a.fits.items() if n != law) > 3 * a.best.holdout_rms_pa


@pytest.fixture(scope="module")
def chambers():
    need_data()
    return {p.stem: lf.analyse_chamber(read_chamber_run(p), PARAMS) for p in CHAMBER_FILES}


def test_leakage_ranking_per_shipped_chamber(chambers):
    assert set(chambers) == {"Aluminium", "Formlabs", "Prusa", "Ultimaker_006", "Ultimaker_010", "Ultimaker_015", "Ultimaker_020"}
    for name, a in chambers.items():
        assert sorted(a.ranking) == sorted(LEAK_LAWS)
        rms = [a.fits[law].holdout_rms_pa for law in a.ranking]
        assert rms == sorted(rms)
        assert a.best.holdout_rms_pa < 0.5 * a.constant_rms_pa, name  # every chamber leaks measurably
    for name in ("Ultimaker_015", "Ultimaker_020"):  # the fast leaks tell the laws apart: linear wins
        a = chambers[name]
        assert a.ranking[0] == "linear" and a.distinguishable()
        assert a.fits["linear"].holdout_rms_pa < 0.7 * a.fits["orifice"].holdout_rms_pa
        assert a.drop_fraction > 0.9
    for name in ("Aluminium", "Formlabs", "Ultimaker_006"):  # < 1 % lost: within one sensor step
        assert not chambers[name].distinguishable() and chambers[name].drop_fraction < 0.01


def test_leak_coefficients_against_aluminium(chambers):
    al = chambers["Aluminium"].fits["linear"].kappa
    ratio = {n: a.fits["linear"].kappa / al for n, a in chambers.items()}
    assert ratio["Aluminium"] == 1.0
    assert 0.5 < ratio["Formlabs"] < 2.0
    assert 1.5 < ratio["Prusa"] < 6.0 and 1.5 < ratio["Ultimaker_010"] < 6.0
    assert ratio["Ultimaker_015"] > 300 and ratio["Ultimaker_020"] > ratio["Ultimaker_015"]
    # the machined chamber: ~0.03 bar lost in 150 s at 7.3 bar gauge -> dp/dt = K p_g, K ~ 3e-5 /s
    k = al * AIR.r_gas_j_per_kg_k * AIR.t_supply_k
    assert 1e-5 < k < 1e-4


def test_plateau_and_empty_end_of_the_fast_chambers(chambers):
    a = chambers["Ultimaker_015"]
    assert 6.0 < a.t_s[a.start] < 7.5  # the supply held it until ~6.8 s
    assert a.gauge_pa[a.stop - 1] < 0.06 * a.gauge_pa[a.start] and a.t_s[a.stop - 1] < 100.0
    assert any("holds for the first" in n for n in a.notes)


def test_polytropic_exponent_scales_the_coefficient():
    need_data()
    run = read_chamber_run(DATA / "air_chamber/Ultimaker_020.csv")
    iso, poly = lf.analyse_chamber(run, PARAMS, 1.0), lf.analyse_chamber(run, PARAMS, 1.4)
    for law in LEAK_LAWS:
        assert poly.fits[law].kappa * 1.4 == pytest.approx(iso.fits[law].kappa, rel=1e-3)
        assert poly.fits[law].holdout_rms_pa == pytest.approx(iso.fits[law].holdout_rms_pa, rel=1e-3)


def test_leakage_command_on_the_shipped_chambers(tmp_path):
    need_data()
    out = tmp_path / "out"
    rc, stdout, err = cli("leakage", *CHAMBER_FILES, "--out", out, "--volume-cm3", 100)
    assert rc == 0, err
    doc = json.loads((out / "leakage.json").read_text())
    assert doc["format"] == "lab-real-data-leakage/1" and doc["baseline"] == "Aluminium"
    assert "isothermal" in doc["assumption"] and "kappa = C / V" in doc["assumption"]
    assert set(doc["chambers"]) == {p.stem for p in CHAMBER_FILES}
    v_mid = lf.arm_mid_volume_m3(PARAMS)
    assert v_mid == pytest.approx(3.72e-4, rel=0.01)  # MODEL.md §1.3
    for name, c in doc["chambers"].items():
        assert sorted(c["ranking"]) == sorted(LEAK_LAWS) and c["best"] == c["ranking"][0]
        lin = c["laws"]["linear"]
        assert lin["ratio_to_baseline"] == pytest.approx(lin["kappa"] / doc["chambers"]["Aluminium"]["laws"]["linear"]["kappa"])
        s = c["scaled_to_arm"]["linear"]
        assert s["coeff_same_decay_in_arm"] == pytest.approx(lin["kappa"] * v_mid)
        assert s["coeff_in_chamber"] == pytest.approx(lin["kappa"] * 1e-4)
        assert s["model_ranges"]["c_lc_kg_s_pa"] == [2e-12, 1e-11]
        assert name in stdout
        for f in c["laws"].values():  # every fitted coefficient with its 95 % interval, in the JSON and the summary
            assert f["kappa_ci95"][0] < f["kappa"] < f["kappa_ci95"][1]
            assert f["p0_ci95_pa"][0] < f["p0_pa"] < f["p0_ci95_pa"][1]
        assert "95 %" in c["summary"]
    # the machined chamber leaks far less than MODEL.md §7.6 assumes for the arm; the worst print far more
    assert doc["chambers"]["Aluminium"]["scaled_to_arm"]["linear"]["decay_kpa_s_at_5bar"] < 0.2
    assert doc["chambers"]["Ultimaker_020"]["scaled_to_arm"]["linear"]["decay_kpa_s_at_5bar"] > 1.1
    page = (out / "leakage.html").read_text()
    assert page.count("<img") == 2 and "MODEL.md §7.6" in page


def test_leakage_without_the_baseline_and_copied_names(tmp_path):
    need_data()
    out = tmp_path / "out"
    rc, stdout, _ = cli("leakage", CHAMBER_FILES[1], "--out", out)
    assert rc == 0 and "no ratios" in stdout
    doc = json.loads((out / "leakage.json").read_text())
    assert doc["baseline"] is None
    assert all(law["ratio_to_baseline"] is None for c in doc["chambers"].values() for law in c["laws"].values())
    twin = tmp_path / "twin" / CHAMBER_FILES[1].name
    twin.parent.mkdir()
    shutil.copy(CHAMBER_FILES[1], twin)
    rc, _, err = cli("leakage", CHAMBER_FILES[1], twin, "--out", tmp_path / "out2")
    assert_one_line_error(rc, err, "two chamber runs are named")
    assert not (tmp_path / "out2").exists()
