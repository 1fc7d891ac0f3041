"""Tests of lab.realdata's friction fits: on a synthetic seal of known parameters, and on the shipped
seals of shared/data/evazillen/friction held out at 7 bar (the command run once per module).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil

import numpy as np
import pytest
from test_realdata import DATA, FRICTION_FILES, LAW, PARAMS, SHIPPED_SEALS, assert_one_line_error, cli, friction_text, need_data

from lab.realdata import friction_fit as ff
from lab.realdata import report
from lab.realdata.readers import read_friction_run, resample
from lab.sim.effects.friction import Friction, stribeck_friction

HOLDOUT = 7.0


def test_models_and_the_plants_law():
    assert len(ff.MODELS) == 8 and ff.MODELS[0] == () and ff.MODELS[-1] == ff.EFFECTS
    assert ff.ARM_BORE_M == PARAMS.cylinders[0].bore_m
    v, p = np.linspace(-0.02, 0.02, 41), np.linspace(1e5, 7e5, 41)
    law = ff.SealLaw(5e-4, 2.0, 3.0, 6e-3, 150.0, 1e-3, 0.02)
    direct = 5e-4 * p + stribeck_friction(v, 2.0, 3.0, 6e-3, 150.0, 1e-3, 0.02, 5e-4 * p)
    np.testing.assert_allclose(law.force_n(v, p), direct, rtol=0, atol=1e-12)
    # the design columns, made with unit parameters, rebuild the same law linearly
    cols = ff._columns(ff.EFFECTS, v, p, 1e-3, 6e-3)
    coef = np.array([5e-4, 2.0, 1.0, 150.0, 0.02 * 5e-4])
    np.testing.assert_allclose(cols @ coef, direct, rtol=1e-12, atol=1e-12)
    assert law.friction_n(0.01, 5e5) == pytest.approx(stribeck_friction(0.01, 2.0, 3.0, 6e-3, 150.0, 1e-3, 0.02, 250.0))


def synthetic_runs(tmp_path, law, bars=(1, 3, 5, 7), seal="Synth", speeds=(6e-3, 13e-3)):
    runs = []
    for k, b in enumerate(bars):
        path = tmp_path / f"{seal}_{b}bar.csv"
        path.write_text(friction_text(law, b, seed=k, cycles=3, speeds=speeds), newline="")
        runs.append(resample(read_friction_run(path)))
    return runs


def test_synthetic_seal_is_recovered_and_its_pressure_term_found(tmp_path):
    runs = synthetic_runs(tmp_path, LAW)
    a = ff.analyse_seal("Synth", runs, HOLDOUT, None, "unknown")
    assert "load" in a.best.effects
    assert a.dominant_effect == "load"
    true = a.fits["coulomb+load"].law  # the generating model's structure recovers its parameters
    assert true.area_m2 == pytest.approx(LAW.area_m2, rel=2e-3)
    assert true.load_coeff == pytest.approx(LAW.load_coeff, rel=0.05)
    assert true.coulomb_n == pytest.approx(LAW.coulomb_n, rel=0.1)
    for v in (6e-3, -13e-3):  # and the best model predicts the sliding friction at 7 bar
        assert a.best.law.friction_n(v, 7e5) == pytest.approx(LAW.friction_n(v, 7e5), rel=0.05)
    # friction grows from 3 N at 1 bar to 9 N at 7 bar: Coulomb friction fitted at 1-5 bar misses 7 bar
    assert a.baseline.holdout_rms_n > 3.0 and a.best.holdout_rms_n < 1.0 and a.margin_pct > 75
    assert a.reduction_alone_n("load") == pytest.approx(a.margin_n, rel=0.05)
    # nested models: more effects never fit the training runs worse
    for name, fit in a.fits.items():
        for other, sup in a.fits.items():
            if set(fit.effects) < set(sup.effects):
                assert sup.train_rms_n <= fit.train_rms_n * (1 + 2e-3), (name, other)


def test_synthetic_seal_without_pressure_term_keeps_coulomb(tmp_path):
    law = ff.SealLaw(5e-4, 4.0, 4.0, 7e-3, 0.0, 1e-3, 0.0)
    a = ff.analyse_seal("Flat", synthetic_runs(tmp_path, law, seal="Flat"), HOLDOUT, 25.0, "test")
    assert a.baseline.holdout_rms_n < 0.5  # the reversals only: nothing to gain over Coulomb friction
    assert a.margin_n < 0.05 and a.fits["coulomb+load"].law.load_coeff < 1e-3
    assert a.baseline.law.coulomb_n == pytest.approx(4.0, rel=0.05)


def test_scaled_to_the_arm_through_the_plants_friction():
    law = ff.SealLaw(5e-4, 5.0, 6.0, 6e-3, 100.0, 1e-3, 0.02)
    s = ff.scaled_to_arm(law, 0.025, [1.0, 7.0], PARAMS)
    k = 0.0762 / 0.025
    assert s["scale"] == pytest.approx(k)
    assert s["piston"]["coulomb_n"] == pytest.approx(5.0 * k) and s["piston"]["static_n"] == pytest.approx(6.0 * k)
    assert s["piston"]["viscous_n_s_m"] == pytest.approx(100.0 * k) and s["piston"]["load_coeff"] == pytest.approx(0.02 / k)
    radii = [c.pulley_radius_m for c in PARAMS.cylinders]
    assert s["tau_c_nm"] == pytest.approx([r * 5.0 * k for r in radii])
    eff = Friction.from_piston(PARAMS, **s["piston"])
    a_arm = PARAMS.cylinders[0].area_m2
    for j, r in enumerate(radii):
        tau = eff.joint_torque_nm(j, 0.01 / r, r * a_arm * 7e5)
        assert s["sliding_at_bar"]["7"]["torque_nm"][j] == pytest.approx(tau)
        assert s["sliding_at_bar"]["7"]["force_n"] == pytest.approx(tau / r, rel=1e-9 if j < 2 else 0.05)
        # r x the piston law at 10 mm/s and 7 bar across the arm's piston
        f = stribeck_friction(0.01, 5 * k, 6 * k, 6e-3, 100 * k, 1e-3 * r / max(radii), 0.02 / k, a_arm * 7e5)
        assert tau == pytest.approx(r * f, rel=1e-9)
    assert s["per_perimeter_n_per_m"] == pytest.approx(5.0 / (math.pi * 0.025))


# ---------------------------------------------------------------------- the shipped seals


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """``real-data friction`` on the 12 shipped runs, holding out 7 bar: (status, stdout, JSON, HTML)."""
    need_data()
    out = tmp_path_factory.mktemp("friction")
    rc, stdout, err = cli("friction", *FRICTION_FILES, "--holdout-bar", HOLDOUT, "--out", out)
    assert rc == 0, err
    return rc, stdout, json.loads((out / "friction.json").read_text()), (out / "friction.html").read_text()


def test_every_shipped_seal_beats_coulomb_at_7_bar(shipped):
    _, stdout, doc, _ = shipped
    assert doc["format"] == "lab-real-data-friction/1" and doc["holdout_bar"] == HOLDOUT
    assert set(doc["seals"]) == set(SHIPPED_SEALS)
    for name, s in doc["seals"].items():
        assert s["train_bar"] == [1.0, 3.0, 5.0] and s["holdout_bar"] == HOLDOUT
        assert len(s["ranking"]) == 8 and s["best"] == s["ranking"][0]
        rms = [round(s["models"][m]["holdout_rms_n"], 3) for m in s["ranking"]]
        assert rms == sorted(rms)  # ties at 1 mN: the simpler model first
        assert round(s["best_holdout_rms_n"], 3) == rms[0]
        # measured: O-ring 2.64 -> 1.46 N, X-ring257 8.28 -> 4.95 N, NAP310 3.86 -> 1.30 N
        assert s["margin_n"] == pytest.approx(s["coulomb_holdout_rms_n"] - s["best_holdout_rms_n"])
        assert s["margin_n"] > 1.0 and s["margin_pct"] > 35.0, name
        assert "load" in s["models"][s["best"]]["effects"]
        # the effect that removes most of the gap: friction grows with pressure
        dom = s["dominant_effect"]
        assert dom["effect"] == "load" and "grows with pressure" in dom["words"]
        assert dom["share_of_gap_pct"] > 90.0
        assert s["effects_alone"]["viscous"]["reduction_n"] < 0.3 * dom["reduction_n"]
        assert f"margin {s['margin_n']:.2f} N" in s["summary"] and s["summary"] in stdout


def test_shipped_effective_areas_and_friction_levels(shipped):
    _, _, doc, _ = shipped
    for name, s in doc["seals"].items():
        bore = SHIPPED_SEALS[name]
        assert s["bore_mm"] == bore
        assert s["area"]["nominal_m2"] == pytest.approx(math.pi * (bore * 1e-3) ** 2 / 4)
        assert 1.003 < s["area"]["ratio"] < 1.03, name  # SOURCE.md: "differs from the nominal by about 1 %"
        best = s["models"][s["best"]]["params"]
        assert 0.005 < best["load_coeff"] < 0.05
        law = ff.SealLaw(**best)
        for v in (6e-3, -13e-3):  # SOURCE.md: sliding friction of roughly 3-8 N (O-ring), rising with pressure
            low, high = abs(law.friction_n(v, 1e5)), abs(law.friction_n(v, 7e5))
            assert 1.0 < low < high < 15.0, name
        coulomb = s["models"]["coulomb"]["params"]
        assert coulomb["load_coeff"] == 0.0 and coulomb["viscous_n_s_m"] == 0.0 and coulomb["static_n"] == coulomb["coulomb_n"]
        assert s["models"]["coulomb+viscous+stribeck+load"]["train_rms_n"] < s["models"]["coulomb"]["train_rms_n"]


def test_json_parameters_reproduce_the_held_out_error(shipped):
    """The JSON holds the model: re-reading the held-out run and evaluating the law gives its RMS."""
    _, _, doc, _ = shipped
    for name, s in doc["seals"].items():
        held = resample(read_friction_run(DATA / f"friction/{name}_7bar.csv"))
        for model in ("coulomb", s["best"]):
            law = ff.SealLaw(**s["models"][model]["params"])
            assert ff.rms_n(law, [held]) == pytest.approx(s["models"][model]["holdout_rms_n"], rel=1e-9)


def test_shipped_seals_scaled_to_the_arm(shipped):
    _, _, doc, _ = shipped
    radii = [c.pulley_radius_m for c in PARAMS.cylinders]
    for name, s in doc["seals"].items():
        sc = s["scaled_to_arm"]
        k = 76.2 / SHIPPED_SEALS[name]
        best = s["models"][s["best"]]["params"]
        assert sc["model"] == s["best"] and sc["bore_used"] == "nominal bore" and sc["scale"] == pytest.approx(k)
        assert sc["piston"]["coulomb_n"] == pytest.approx(best["coulomb_n"] * k)
        assert sc["piston"]["load_coeff"] == pytest.approx(best["load_coeff"] / k)
        assert sc["tau_c_nm"] == pytest.approx([r * best["coulomb_n"] * k for r in radii])
        assert sc["model_ranges"]["tau_c_nm_j1_j2"] == [1.3, 1.9]
        # these printed seals, scaled to 76.2 mm, rub less than MODEL.md §7.1 assumes (F_C 40-60 N)
        assert sc["sliding_at_bar"]["7"]["force_n"] < 60.0
        assert set(sc["sliding_at_bar"]) == {"1", "3", "5", "7"}


def test_shipped_report_and_notes(shipped):
    _, _, doc, page = shipped
    assert page.count("<img") == 4  # a loop figure per seal and the RMS bars
    assert page.count("<td>held out</td>") == 3  # one held-out run per seal in the files tables
    assert "MODEL.md §7.1" in page and "X-ring257" in page
    drift = doc["seals"]["X-ring257"]["notes"]
    assert any("X-ring257_7bar.csv" in n and "not stationary" in n for n in drift)  # +19 % over the 7 bar run


# ----------------------------------------------------------------------- other seal names


@pytest.fixture()
def unknown_seal(tmp_path):
    """Three shipped O-ring runs renamed to a seal the readers do not know (PK, not shipped)."""
    need_data()
    paths = []
    for b in (1, 3, 7):
        p = tmp_path / f"PK_{b}bar.csv"
        shutil.copy(DATA / f"friction/O-ring_{b}bar.csv", p)
        paths.append(p)
    return paths


def test_unknown_seal_fits_its_effective_area(tmp_path, unknown_seal):
    out = tmp_path / "out"
    rc, stdout, err = cli("friction", *unknown_seal, "--holdout-bar", 7, "--out", out)
    assert rc == 0, err
    s = json.loads((out / "friction.json").read_text())["seals"]["PK"]
    assert s["bore_mm"] is None and s["area"]["nominal_m2"] is None and s["area"]["ratio"] is None
    assert s["scaled_to_arm"]["bore_used"] == "circle of the fitted effective area"
    d = s["scaled_to_arm"]["bore_m"]
    assert d == pytest.approx(math.sqrt(4 * s["area"]["fitted_m2"] / math.pi)) and 0.0250 < d < 0.0256
    assert s["margin_n"] > 0
    rc, _, err = cli("friction", *unknown_seal, "--holdout-bar", 7, "--out", out, "--bore-mm", 25)
    assert rc == 0, err
    s = json.loads((out / "friction.json").read_text())["seals"]["PK"]
    assert s["bore_mm"] == 25.0 and s["bore_source"] == "--bore-mm" and s["scaled_to_arm"]["bore_used"] == "nominal bore"


def test_missing_held_out_pressure_or_too_few_pressures(tmp_path, unknown_seal):
    out = tmp_path / "out"
    rc, _, err = cli("friction", *unknown_seal, "--holdout-bar", 5, "--out", out)
    assert_one_line_error(rc, err, "seal 'PK': no run at the held-out 5 bar", "it has 1, 3, 7 bar")
    rc, _, err = cli("friction", unknown_seal[0], unknown_seal[2], "--holdout-bar", 7, "--out", out)
    assert_one_line_error(rc, err, "seal 'PK'", "two or more pressures besides the held-out 7 bar")
    assert not out.exists()


def test_seals_without_the_held_out_pressure_are_skipped_beside_others(tmp_path, unknown_seal):
    """With several seals, one that cannot be held out at P is skipped with a note; a copy is noticed."""
    extra = tmp_path / "Stadium_1bar.csv"
    shutil.copy(DATA / "friction/NAP310_1bar.csv", extra)
    out = tmp_path / "out"
    rc, stdout, err = cli("friction", *unknown_seal, extra, "--holdout-bar", 7, "--out", out)
    assert rc == 0, err
    doc = json.loads((out / "friction.json").read_text())
    assert set(doc["seals"]) == {"PK"} and set(doc["skipped"]) == {"Stadium"}
    assert "note: skipped seal 'Stadium': no run at the held-out 7 bar" in stdout
    rc, stdout, err = cli("friction", *unknown_seal, DATA / "friction/O-ring_1bar.csv", "--holdout-bar", 7, "--out", out)
    assert rc == 0, err
    copy = f"{DATA / 'friction/O-ring_1bar.csv'} has the same bytes as {unknown_seal[0]}"
    assert f"note: {copy}" in stdout
    assert json.loads((out / "friction.json").read_text())["notes"] == [f"{copy}: the same measurement under two names?"]


# --------------------------------------------------------- intervals and identifiability (issue 12)


def test_every_fitted_parameter_has_an_interval(tmp_path):
    a = ff.analyse_seal("Synth", synthetic_runs(tmp_path, LAW), HOLDOUT, None, "unknown")
    for name, fit in a.fits.items():
        fitted = {"area_m2", "coulomb_n", "smoothing_m_s"}
        fitted |= {"static_n", "stribeck_m_s"} if "stribeck" in fit.effects else set()
        fitted |= {"viscous_n_s_m"} if "viscous" in fit.effects else set()
        fitted |= {"load_coeff"} if "load" in fit.effects else set()
        assert set(fit.intervals) == fitted, name
        for p, (lo, hi) in fit.intervals.items():
            assert lo <= getattr(fit.law, p) <= hi and hi > lo, (name, p)
    true = a.fits["coulomb+load"]  # the generating model: its friction parameters inside their intervals
    for p in ("coulomb_n", "load_coeff"):
        lo, hi = true.intervals[p]
        assert lo <= getattr(LAW, p) <= hi, p
    # the area's interval is 0.03 % wide and misses the truth by as much: v_eps ends on its bound (the
    # step reversals of these files are sharper than the differentiator sees), a model error, not noise
    assert true.law.area_m2 == pytest.approx(LAW.area_m2, rel=1e-3)
    assert true.not_identifiable == ()  # two speeds, four pressures: nothing confounded


def test_coulomb_and_viscous_at_one_speed_are_not_identifiable(tmp_path):
    """Issue 12: a piston at one speed cannot separate F_C from b v; never a confident 0."""
    law = ff.SealLaw(5e-4, 3.0, 3.0, 7e-3, 150.0, 1e-3, 0.0)
    runs = synthetic_runs(tmp_path, law, seal="OneSpeed", speeds=(8e-3, 8e-3))
    a = ff.analyse_seal("OneSpeed", runs, HOLDOUT, 25.0, "test")
    fit = a.fits["coulomb+viscous"]
    flags = [f for f in fit.not_identifiable if set(f["params"]) == {"coulomb_n", "viscous_n_s_m"}]
    assert flags and abs(flags[0]["correlation"]) > ff.CORRELATION_LIMIT and "one speed" in flags[0]["why"]
    # the fit puts it all in F_C (b = 0 at its bound): flagged, so never reported as a confident 0
    assert fit.law.viscous_n_s_m < 20.0 and "viscous_n_s_m" in report._flagged(fit)
    assert report._ni(fit, "viscous_n_s_m", ".1f").endswith("(n.i.)")
    # what the data do determine: the sliding friction at that speed, F_C + b v = 4.2 N
    assert fit.law.coulomb_n + fit.law.viscous_n_s_m * 8e-3 == pytest.approx(4.2, rel=0.03)
    # one speed each way (6 in, 13 out, as the shipped runs) is no better: sgn v and v are both functions
    # of the direction alone, and the pressure force takes the level
    two = ff.analyse_seal("TwoSpeeds", synthetic_runs(tmp_path, law, seal="TwoSpeeds"), HOLDOUT, 25.0, "test")
    assert any(set(f["params"]) == {"coulomb_n", "viscous_n_s_m"} for f in two.fits["coulomb+viscous"].not_identifiable)


def test_the_report_flags_what_is_not_identifiable(tmp_path):
    law = ff.SealLaw(5e-4, 3.0, 3.0, 7e-3, 150.0, 1e-3, 0.0)
    paths = []
    for k, b in enumerate((1, 3, 5, 7)):
        paths.append(tmp_path / f"OneSpeed_{b}bar.csv")
        paths[-1].write_text(friction_text(law, b, seed=k, cycles=3, speeds=(8e-3, 8e-3)), newline="")
    out = tmp_path / "out"
    rc, stdout, err = cli("friction", *paths, "--holdout-bar", HOLDOUT, "--out", out)
    assert rc == 0, err
    s = json.loads((out / "friction.json").read_text())["seals"]["OneSpeed"]
    m = s["models"]["coulomb+viscous"]
    assert {"coulomb_n", "viscous_n_s_m"} <= set(m["ci95"])
    assert any(set(f["params"]) == {"coulomb_n", "viscous_n_s_m"} for f in m["not_identifiable"])
    page = (out / "friction.html").read_text()
    assert "(n.i.)" in page and "not identifiable" in page and "95 % interval" in page


def _with_rms(a, rms: dict):
    """``a`` with the held-out RMS of some models replaced (to state the summary's cases exactly)."""
    fits = {n: dataclasses.replace(f, holdout_rms_n=rms.get(n, f.holdout_rms_n)) for n, f in a.fits.items()}
    ranking = tuple(sorted(fits, key=lambda n: fits[n].holdout_rms_n))
    return dataclasses.replace(a, fits=fits, ranking=ranking)


def test_honest_summaries(tmp_path):
    """ "removes most" only above half of the gap; within the noise is no difference, said first."""
    a = ff.analyse_seal("Synth", synthetic_runs(tmp_path, LAW), HOLDOUT, None, "unknown")
    high = {n: 5.0 for n in a.fits}
    # best 2 N under Coulomb's 5 N; the pressure term alone removes 0.8 of the 3 N: 27 %, not "most"
    part = _with_rms(a, {**high, "coulomb+viscous+stribeck+load": 2.0, "coulomb+load": 4.2})
    text = report.seal_summary(part)
    assert "removes most" not in text and "removes 0.80 N, 27 % of the gap" in text
    most = _with_rms(a, {**high, "coulomb+viscous+stribeck+load": 2.0, "coulomb+load": 2.3})
    assert "removes most of the gap: 2.70 N, 90 %" in report.seal_summary(most)
    # a best model within the noise of Coulomb: "no model beats Coulomb" in the first words
    tie = _with_rms(a, {**high, "coulomb+load": 5.0 - a.noise_n / 2})
    text = report.seal_summary(tie)
    assert text.startswith("Synth at the held-out 7 bar: no model beats Coulomb friction") and "no difference" in text
    assert not tie.beats_coulomb and tie.dominant_effect is None
    exact = _with_rms(a, high)  # Coulomb itself best (a 2e-16 N difference is none)
    assert report.seal_summary(exact).startswith("Synth at the held-out 7 bar: no model beats Coulomb friction")


# ------------------------------------------------------------- bad inputs (issue 13 items 8-9)


def _write_seal(tmp_path, law, seal, change=None, bars=(1, 3, 5, 7)):
    """Synthetic friction files of ``seal``; ``change(bar, columns) -> columns`` edits a file's rows."""
    paths = []
    for k, b in enumerate(bars):
        rows = [line.split("\t") for line in friction_text(law, b, seed=k, cycles=3).split("\r\n")]
        if change is not None:
            rows = [change(b, r) for r in rows]
        paths.append(tmp_path / f"{seal}_{b}bar.csv")
        paths[-1].write_text("\r\n".join("\t".join(r) for r in rows), newline="")
    return paths


def test_a_force_column_of_zeros_is_one_line_exit_2(tmp_path):
    paths = _write_seal(tmp_path, LAW, "Dead", lambda b, r: [*r[:6], "0.000"])
    out = tmp_path / "out"
    rc, _, err = cli("friction", *paths, "--holdout-bar", HOLDOUT, "--out", out)
    assert_one_line_error(rc, err, "Dead_1bar.csv", "column 7 (force_n)", "no load-cell signal")
    assert not out.exists()


def test_a_flipped_force_sign_is_one_line_exit_2(tmp_path):
    paths = _write_seal(tmp_path, LAW, "Flip", lambda b, r: [*r[:6], f"{-float(r[6]):.3f}"])
    out = tmp_path / "out"
    rc, _, err = cli("friction", *paths, "--holdout-bar", HOLDOUT, "--out", out)
    assert_one_line_error(rc, err, "seal 'Flip'", "column 7 (force_n)", "sign flipped")
    assert not out.exists()


def test_swapped_columns_in_the_held_out_file_warn(tmp_path):
    """A 6 mm seal (forces below 16 N, so the swapped file still reads as bar): the held-out 3 bar file
    with force and pressure swapped used to give a huge held-out error and exit 0 without a word."""
    small = ff.SealLaw(2.8e-5, 1.0, 1.0, 7e-3, 0.0, 1e-3, 0.0)
    paths = _write_seal(tmp_path, small, "Tiny", lambda b, r: [*r[:5], r[6], r[5]] if b == 3 else r)
    out = tmp_path / "out"
    rc, stdout, err = cli("friction", *paths, "--holdout-bar", 3, "--out", out)
    assert rc == 0, err
    lines = err.strip().split("\n")
    assert lines and all(line.startswith("warning: Tiny: ") for line in lines)
    assert any("Tiny_3bar.csv" in line and "swapped" in line for line in lines)
    doc = json.loads((out / "friction.json").read_text())
    assert doc["warnings"] and doc["seals"]["Tiny"]["warnings"]
    assert any("Tiny_3bar.csv" in w for w in doc["warnings"])
    assert "Warnings: the inputs look wrong" in (out / "friction.html").read_text()


def test_every_column_of_the_report_has_a_header(shipped):
    """Issue 14: the ranking table's third column (the model in words) had a blank header."""
    page = shipped[3]
    headers = re.findall(r"<th>(.*?)</th>", page)
    assert headers and all(h.strip() for h in headers), [h for h in headers if not h.strip()]
    assert "<th>model</th><th>terms</th>" in page
