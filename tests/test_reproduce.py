"""``lab.reproduce.reproduce(out, quick=True)``: E1-E4 of MODEL.md §6 in one run.

One module-scoped run (about 20-60 s). Its results.json must carry the issue's keys, every
number finite, and the paper's claims as the issue bounds them; claims.md lists every claim;
the figures are real PNG files; nothing temporary is left behind.
"""

from __future__ import annotations

import json
import math
import traceback
from pathlib import Path

import pytest

from lab.reproduce import reproduce

FIGURES = (
    "fig02_orifice_fit.png",
    "fig02b_orifice_area.png",
    "fig03_surface_fit.png",
    "fig04_torque_tracking.png",
    "fig04b_kp_sweep.png",
    "fig04c_ideal_decay.png",
    "fig06_trajectory.png",
    "fig07_errors_slotine_li.png",
    "fig08_errors_computed_torque.png",
    "fig10_50N_path.png",
    "fig11_50N_force.png",
    "fig12_50N_pressures.png",
    "fig13_220N_path.png",
    "fig14_220N_force.png",
    "fig15_220N_pressures.png",
)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FREQS = ("1", "2", "5")


@pytest.fixture(scope="module")
def outcome(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    try:
        results = reproduce(out, quick=True, log=lambda s: None)
    except Exception:  # recorded: test_reproduce_completes reports it, the others skip
        return out, None, traceback.format_exc()
    return out, results, None


@pytest.fixture(scope="module")
def done(outcome):
    out, results, error = outcome
    if error is not None:
        pytest.skip(f"reproduce() raised (see test_reproduce_completes): {error.strip().splitlines()[-1]}")
    return out, results


@pytest.fixture(scope="module")
def results_json(done) -> dict:
    out, _ = done
    return json.loads((out / "results.json").read_text())


def finite_numbers(obj, where: str = ""):
    """Every number in a JSON tree, with its path."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from finite_numbers(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            yield from finite_numbers(v, f"{where}[{k}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield where, obj


def test_reproduce_completes(outcome):
    _, results, error = outcome
    assert error is None, error
    assert isinstance(results, dict)


def test_results_json_matches_the_returned_dict(done, results_json):
    _, results = done
    assert results_json == json.loads(json.dumps(results))
    assert results_json["quick"] is True


def test_results_keys(results_json):
    e1, e2, e3, e4 = (results_json[k] for k in ("E1", "E2", "E3", "E4"))
    for key in ("orifice_misfit_pct", "surface_misfit_pct", "area_linearity_pct"):
        assert isinstance(e1[key], float), key
    for key in ("nonlinear_peak_err_pct", "proportional_peak_err_pct"):
        assert set(e2[key]) == set(FREQS), key
    assert isinstance(e2["proportional_gain_ma_per_nm"], float)
    assert isinstance(e2["ideal_decay_rate_error_pct"], float)
    for key in ("slotine_li_rms_deg", "computed_torque_rms_deg", "ideal_rms_deg"):
        assert len(e3[key]) == 3, key
    assert set(e4) >= {"50", "220"}
    for force in ("50", "220"):
        for key in ("sensor_mean_n", "estimate_rms_err_n", "xy_rms_mm"):
            assert isinstance(e4[force][key], float), (force, key)
    assert isinstance(results_json["claims_hold"], bool)


def test_every_number_finite(results_json):
    numbers = list(finite_numbers(results_json))
    assert len(numbers) > 40
    bad = [(w, v) for w, v in numbers if not math.isfinite(v)]
    assert not bad


def test_e1_claims(results_json):
    e1 = results_json["E1"]
    assert e1["orifice_misfit_pct"] >= 10.0  # (14) fits poorly (Fig. 2)
    assert e1["surface_misfit_pct"] <= 3.0  # the quadratic fits well (Fig. 3)
    assert 0.0 <= e1["area_linearity_pct"] <= 10.0  # A_e roughly linear in i


def test_e2_claims(results_json):
    e2 = results_json["E2"]
    nl, prop = e2["nonlinear_peak_err_pct"], e2["proportional_peak_err_pct"]
    assert nl["1"] <= 5.0  # "tiny error at 1 Hz"
    assert 5.0 <= nl["5"] <= 30.0  # "about 15 % at 5 Hz"
    assert prop["5"] >= 50.0  # proportional control "fails completely" at 5 Hz
    # the errors grow with frequency, and the nonlinear law beats the best proportional one
    assert nl["1"] <= nl["2"] <= nl["5"] and prop["1"] <= prop["2"] <= prop["5"]
    assert all(nl[f] < prop[f] for f in FREQS)
    assert e2["ideal_decay_rate_error_pct"] <= 10.0  # e(t) = e(0) exp(-K t), (19)
    assert e2["proportional_gain_ma_per_nm"] > 0.0


def test_e3_claims(results_json):
    e3 = results_json["E3"]
    for outer in ("slotine_li", "computed_torque"):
        rms = e3[f"{outer}_rms_deg"]
        assert all(0.3 <= v <= 3.0 for v in rms), (outer, rms)
    assert max(e3["ideal_rms_deg"]) < 0.05


def test_e4_claims(results_json):
    for force in ("50", "220"):
        r = results_json["E4"][force]
        f = float(force)
        assert abs(r["sensor_mean_n"] - f) <= 0.1 * f, force
        assert 0.0 <= r["estimate_rms_err_n"] <= 10.0, force
        assert r["xy_rms_mm"] > 0.0


def test_claims_hold_and_claims_md_lists_them(done, results_json):
    out, _ = done
    assert results_json["claims_hold"] is True
    text = (out / "claims.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| E")]
    experiments = [row.split("|")[1].strip() for row in rows]
    # E1: 3 claims, E2: 4, E3: one per outer loop and the ideal plant, E4: per force 3, and the capacity
    assert experiments.count("E1") == 3
    assert experiments.count("E2") == 4
    assert experiments.count("E3") == 3
    assert experiments.count("E4") == 7
    assert all(row.rstrip().endswith("| yes |") for row in rows), rows
    assert "**no**" not in text


@pytest.mark.parametrize("name", FIGURES)
def test_figure_is_a_png(done, name):
    out, _ = done
    path = out / name
    assert path.is_file(), name
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000
    assert data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"


def test_no_temporary_files_left(done):
    out, _ = done
    leftovers = [p for p in Path(out).rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers


def test_e1_runs_written(done):
    out, results = done
    runs = sorted((out / "e1_runs").glob("*.csv"))
    assert len(runs) == results["E1"]["n_runs"] == 10  # quick: 5 currents, fill and exhaust
    for csv in runs:
        assert csv.with_suffix(".json").is_file()
