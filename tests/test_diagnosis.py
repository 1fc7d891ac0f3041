"""The sim-to-real diagnosis (lab.diagnosis): its pieces, its command, and bad input.

The blind study (runs made with effects the diagnoser is not told about) is in
tests/test_diagnosis_blind.py.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lab.diagnosis import FORMAT, DiagnosisInputError, diagnose
from lab.diagnosis import command as diag_command
from lab.diagnosis import significance as sig
from lab.diagnosis.bundle import Bundle
from lab.diagnosis.chamber import anchor_kernel
from lab.diagnosis.data import load_run
from lab.diagnosis.flows import ValveSet, plant_band
from lab.diagnosis.model import KnownEffectError, Model, known_terms, plant_known
from lab.diagnosis.rigid import dahl_state
from lab.logs import read_run, write_run
from lab.model.valve import chamber_flows_w, plant_band_pa
from lab.params import load_params
from lab.sim import experiments as ex
from lab.sim.effects.delay import delayed
from lab.sim.effects.flow_saturation import saturated
from lab.sim.effects.valve_dynamics import spool_lag

SUBSYSTEMS = {"valve_flow", "chamber", "rigid_body", "tip_force"}
EFFECTS = {
    "friction",
    "valve_dynamics",
    "flow_saturation",
    "supply_pressure_drop",
    "heat_transfer",
    "leakage",
    "delay",
    "payload",
}


def _write(result, meta, path: Path) -> Path:
    write_run(path, result.columns, meta)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A few short simulated runs: clean, with a 40 Hz spool, clean without sensor noise."""
    d = tmp_path_factory.mktemp("diag_runs")
    sine = ex.TorqueSineSettings(frequency_hz=2.0, offset_nm=5.0, duration_s=3.0)
    out = {}
    out["clean"] = _write(*ex.run_torque_sine(sine, ex.PlantSettings(), seed=3), d / "clean.csv")
    out["spool"] = _write(*ex.run_torque_sine(sine, ex.PlantSettings(valve_dynamics=True, substeps=4), seed=4), d / "spool.csv")
    out["noiseless"] = _write(*ex.run_torque_sine(sine, ex.PlantSettings(sensor_noise=False), seed=5), d / "noiseless.csv")
    return out


# --------------------------------------------------------------------------- pieces


def test_valve_set_matches_the_plant_valve_law():
    params = load_params()
    vs = ValveSet(params.valves)
    rng = np.random.default_rng(1)
    n = 400
    i = rng.uniform(-12, 12, (n, 3))
    i[::7] = 0.0
    pa, pb = rng.uniform(0.5e5, 9e5, (n, 3)), rng.uniform(0.5e5, 9e5, (n, 3))
    ps = rng.uniform(6e5, 8e5, n)
    lo, hi = plant_band(params.air.p_atm_pa, ps[:, None])
    ua, ub = vs.flows(i, pa, pb, ps[:, None], lo, hi)
    for k in range(n):
        band = plant_band_pa(params.air, ps[k])
        assert math.isclose(lo[k, 0], band[0]) and math.isclose(hi[k, 0], band[1])
        for j in range(3):
            ref = chamber_flows_w(params.valves[j], i[k, j], pa[k, j], pb[k, j], ps[k], *band)
            assert ua[k, j] == pytest.approx(ref[0], rel=1e-12, abs=1e-9)
            assert ub[k, j] == pytest.approx(ref[1], rel=1e-12, abs=1e-9)


def test_current_transforms():
    dt = 0.002
    i = np.zeros((400, 3))
    i[10:] = 5.0
    lag = spool_lag(i, np.full(3, 40.0), dt)
    assert np.all(lag[:10] == 0.0) and lag[10, 0] > 0.0
    assert lag[-1] == pytest.approx(np.full(3, 5.0), rel=1e-6)  # unit gain
    assert np.all(spool_lag(i, np.full(3, np.inf), dt) == i)
    d = delayed(i, np.array([0.004, 0.0, 0.003]), dt)
    assert np.all(d[:, 1] == i[:, 1])
    assert np.all(d[12:, 0] == 5.0) and np.all(d[:12, 0] == 0.0)  # two rows late
    assert d[11, 2] == pytest.approx(2.5)  # half a row: the row's average
    assert np.all(np.abs(saturated(i * 2, [3.0, 20.0, 1.0])) <= [3.0, 20.0, 1.0])


def test_model_current_composes_as_the_plant_does():
    """The valve's current in the model: the driver's limit first, then the current-stage
    effects in the plant's order; two delays add, two spool lags cascade (a hidden lag on top of
    a known spool), two saturations take the lower limit."""
    from types import SimpleNamespace

    from lab.diagnosis.model import DRIVER_LIMIT, Term

    dt = 0.002
    i = np.zeros((300, 3))
    i[10:] = 8.0
    c = SimpleNamespace(i=i, dt=dt, valves=SimpleNamespace(i_max=np.full(3, 10.0)))

    def term(effect, key, value, known=False):
        return Term(effect, {j: {key: value} for j in range(3)}, known=known)

    model = Model(
        (
            term("flow_saturation", "i_sat_ma", 6.0),
            term("valve_dynamics", "bandwidth_hz", 40.0, known=True),
            term("delay", "delay_s", 0.004),
            term(DRIVER_LIMIT, "current_limit_ma", 7.0, known=True),
            term("valve_dynamics", "bandwidth_hz", 15.0),
            term("delay", "delay_s", 0.002),
            term("flow_saturation", "i_sat_ma", 5.0),
        )
    )
    expected = saturated(spool_lag(spool_lag(delayed(np.clip(i, -7, 7), np.full(3, 0.006), dt), 40.0, dt), 15.0, dt), 5.0)
    np.testing.assert_allclose(model.current(c), expected, rtol=0, atol=1e-12)
    assert Model().current(c) is None


def test_dahl_state_tends_to_the_sign_of_the_speed():
    qd = np.concatenate([np.full(200, 0.5), np.full(200, -0.5)])
    s = dahl_state(qd, np.array([20.0, 2000.0]), 0.002)
    assert s[199, 1] == pytest.approx(1.0) and s[-1, 1] == pytest.approx(-1.0)
    assert abs(s[5, 0]) < 0.5  # a soft presliding spring takes some travel
    assert np.all(np.abs(s) <= 1.0 + 1e-12)


def test_anchor_kernel_extrapolates_a_line_exactly():
    offsets, w = anchor_kernel(0.002)
    assert np.all(offsets < 0)  # strictly the samples before the window
    x = 3.0 + 2.0 * offsets
    assert float(np.dot(w, x)) == pytest.approx(3.0)


def test_noise_free_run_is_predicted_to_rounding(runs):
    """The chamber simulator reproduces the plant: without sensor noise its errors are ~0."""
    bundle = Bundle([load_run(runs["noiseless"])], load_params())
    err = bundle.base_errors[0]
    assert float(np.sqrt(np.mean(err**2))) < 5.0  # Pa, against 300 Pa of sensor noise
    assert not bundle.has_rigid  # every joint locked


def test_significance_needs_z_shrink_and_size():
    good = sig.HeldOutTest(improvement=10.0, noise_sd=1.0, noise_power=100.0, gap_before=0.1, gap_after=0.02)
    assert good.significant and good.z == 10.0 and good.shrink == pytest.approx(0.8)
    assert not sig.HeldOutTest(3.0, 1.0, 100.0, 0.1, 0.02).significant  # z below Z_CRIT
    assert sig.Z_CRIT > 3.0
    assert not sig.HeldOutTest(10.0, 1.0, 100.0, 0.1, 0.095).significant  # too small a shrink
    assert not sig.HeldOutTest(1.0, 0.01, 1e6, 0.1, 0.02).significant  # a speck of the noise power
    assert good.p_value() < 1e-20


# --------------------------------------------------------------------------- the API and the document


def _check_document(doc: dict, run_names: list[str]) -> None:
    assert doc["format"] == FORMAT == "pneumatic-diagnosis/1"
    assert doc["runs"] == run_names
    assert isinstance(doc["validation"], str) and "held out" in doc["validation"]
    gap = doc["gap"]
    assert isinstance(gap["metric"], str)
    assert set(gap["by_subsystem"]) == SUBSYSTEMS
    assert set(gap["by_joint"]) == {"1", "2", "3"}
    assert gap["total"] >= 0.0
    assert set(doc["where"]) >= {"subsystem", "joints", "band_hz", "condition"}
    assert {c["effect"] for c in doc["candidates"]} <= EFFECTS
    for c in doc["candidates"]:
        assert set(c) >= {"effect", "joints", "params", "gap_before", "gap_after", "shrink", "significant"}
        assert c["gap_before"] == gap["total"]
        assert not c["significant"] or c["shrink"] >= sig.MIN_SHRINK  # significant means a practical shrink too
        if c["gap_before"] > 0:
            assert c["shrink"] == pytest.approx(1.0 - c["gap_after"] / c["gap_before"])
        assert all(j in (1, 2, 3) for j in c["joints"])
    excess = [c["excess_after"] for c in doc["candidates"]]
    assert excess == sorted(excess)  # best first: the least held-out excess left
    v = doc["verdict"]
    if v["effect"] == "none":
        assert v["joints"] == [] and not any(c["significant"] for c in doc["candidates"])
    else:
        first = next(c for c in doc["candidates"] if c["significant"])
        assert (v["effect"], v["joints"]) == (first["effect"], first["joints"])
        assert v["effects"][0]["effect"] == first["effect"] and v["shrink"] >= first["shrink"] - 1e-9
        # forward selection: each entry's share of the nominal gap, down to the combined shrink
        assert sum(e["shrink_added"] for e in v["effects"]) == pytest.approx(v["shrink"])
        assert v["effects"][-1]["gap_after"] == pytest.approx(gap["total"] * (1.0 - v["shrink"]))
        assert len({e["effect"] for e in v["effects"]}) == len(v["effects"])
        assert all(e["shrink_added"] > 0.0 for e in v["effects"])
    json.dumps(doc, allow_nan=False)


def test_clean_run_is_none(runs):
    messages: list[str] = []
    doc = diagnose([runs["clean"]], progress=messages.append)
    _check_document(doc, ["clean.csv"])
    v = doc["verdict"]
    assert (v["effect"], v["joints"], v["shrink"], v["effects"]) == ("none", [], 0.0, [])
    assert not any(c["significant"] for c in doc["candidates"])
    assert doc["nominal"]["known"] == []
    assert any("candidate" in m for m in messages)


def test_spool_lag_is_found(runs):
    doc = diagnose([runs["spool"]])
    _check_document(doc, ["spool.csv"])
    assert doc["verdict"]["effect"] == "valve_dynamics"
    assert 1 in doc["verdict"]["joints"] and doc["verdict"]["shrink"] > 0.5
    bandwidth = doc["candidates"][0]["params"]["bandwidth_hz"]  # one joint: a number; several: by joint
    bandwidth = bandwidth["1"] if isinstance(bandwidth, dict) else bandwidth
    assert 25.0 < bandwidth < 60.0  # the plant's spool: 40 Hz
    assert doc["where"]["subsystem"] in ("valve_flow", "chamber")


# --------------------------------------------------------------------------- known baseline

BENCH_KNOWN = plant_known()  # the bench plant: the datasheet spool, MODEL.md §7.1's seals


@pytest.fixture(scope="module")
def bench_runs(tmp_path_factory) -> dict[str, list[Path]]:
    """Runs of the bench plant (40 Hz spool, seal friction, the 10 mA driver): a torque sine
    with the arm held and the first 6 s of the E3 trajectory; with no hidden effect, and with a
    1.5 kg payload hidden, and with a 25 Hz spool lag hidden on joint 2 behind the bench's own."""
    from lab.sim import motion_experiments as mx

    d = tmp_path_factory.mktemp("bench_runs")
    out = {}
    hidden_effects = (("plain", ()), ("payload", ("payload:mass_kg=1.5",)), ("lag", ("valve_dynamics:joints=2,natural_hz=25",)))
    for name, hidden in hidden_effects:
        ps = ex.PlantSettings(valve_dynamics=True, friction=True, effects=hidden)
        sine = ex.TorqueSineSettings(joint=1, frequency_hz=2.0, offset_nm=4.0, duration_s=3.0)
        out[name] = [
            _write(*ex.run_torque_sine(sine, ps, seed=11), d / f"{name}_sine.csv"),
            _write(*mx.run_trajectory(mx.TrajectorySettings(duration_s=6.0), ps, 12), d / f"{name}_traj.csv"),
        ]
    return out


def test_the_bench_plant_against_the_paper_model_shows_its_lag_and_friction(bench_runs):
    doc = diagnose(bench_runs["plain"])
    _check_document(doc, ["plain_sine.csv", "plain_traj.csv"])
    assert doc["nominal"]["known"] == []
    chosen = {e["effect"] for e in doc["verdict"]["effects"]}
    assert chosen >= {"friction", "valve_dynamics"}, doc["verdict"]


def test_known_baseline_gives_none_without_a_hidden_effect(bench_runs):
    doc = diagnose(bench_runs["plain"], known=BENCH_KNOWN)
    _check_document(doc, ["plain_sine.csv", "plain_traj.csv"])
    nominal = doc["nominal"]
    assert [k["effect"] for k in nominal["known"]] == BENCH_KNOWN and "known" in nominal["model"]
    assert nominal["known"][0]["params"]["bandwidth_hz"]["1"] == 40.0
    assert nominal["gap_without_known"] > 3 * doc["gap"]["total"]  # the known effects were most of the gap
    v = doc["verdict"]
    assert (v["effect"], v["effects"]) == ("none", []), v
    assert not any(c["significant"] for c in doc["candidates"])


def test_known_baseline_names_the_hidden_effect(bench_runs):
    doc = diagnose(bench_runs["payload"], known=BENCH_KNOWN)
    v = doc["verdict"]
    assert [e["effect"] for e in v["effects"]] == ["payload"], v
    assert v["effects"][0]["params"]["mass_kg"] == pytest.approx(1.5, rel=0.15)
    assert v["shrink"] > 0.8


def test_a_hidden_lag_behind_the_known_spool_is_found_as_a_cascade(bench_runs):
    """The plant's second spool follows the first; the diagnosis fits its lag on top of the
    known 40 Hz spool (a cascade too), so it names it on its joint at its own frequency."""
    v = diagnose(bench_runs["lag"], known=BENCH_KNOWN)["verdict"]
    assert [(e["effect"], e["joints"]) for e in v["effects"]] == [("valve_dynamics", [2])], v
    assert v["effects"][0]["params"]["bandwidth_hz"] == pytest.approx(25.0, rel=0.2)


def test_known_effects_are_parsed_like_simulate_effects():
    assert plant_known() == ["valve_dynamics", "friction"]
    assert plant_known(False, True, 6.0) == ["friction", "driver_limit:current_limit_ma=6"]
    params = load_params()
    terms = known_terms(
        ["delay:joints=2,delay_s=0.004", "driver_limit:current_limit_ma=6", "leakage:joints=1+3,cross_coeff=1e-11"], params
    )
    assert [t.effect for t in terms] == ["delay", "driver_limit", "leakage"]
    assert terms[0].params == {1: {"delay_s": 0.004}}
    assert sorted(terms[2].params) == [0, 2] and terms[2].params[0]["cross_coeff_kg_s_pa"] == 1e-11
    model = Model(tuple(terms))
    i = np.full((50, 3), 8.0)

    class Level:  # what Model.current reads of a chamber level
        dt = 0.002
        valves = ValveSet(params.valves)

    Level.i = i
    i_v = model.current(Level)
    assert np.all(i_v[:, [0, 2]] == 6.0)  # the driver clips every joint
    assert np.all(i_v[:2, 1] == 0.0) and np.all(i_v[3:, 1] == 6.0)  # joint 2: two rows late, then clipped
    for bad, needle in (
        ("nonsense", "unknown effect"),
        ("delay:delay_s=abc", "delay_s"),
        ("driver_limit:current_limit_ma=20", "(0, 10]"),
    ):
        with pytest.raises(KnownEffectError, match="--known") as err:
            known_terms([bad], params)
        assert needle in str(err.value)


def test_command_takes_known_effects_and_refuses_a_bad_one(runs, tmp_path, capsys):
    out = tmp_path / "k"
    rc = diag_command.run(_parse([str(runs["spool"]), "--out", str(out), "--known", "valve_dynamics", "--quiet"]))
    assert rc == 0
    text = capsys.readouterr().out
    assert "baseline:" in text and "valve_dynamics" in text and "verdict: none" in text
    doc = json.loads((out / "diagnosis.json").read_text())
    assert doc["nominal"]["known"][0]["spec"] == "valve_dynamics"
    bad = tmp_path / "bad"
    rc = diag_command.run(_parse([str(runs["spool"]), "--out", str(bad), "--known", "valve_dynamics:natural_hz=-3"]))
    assert rc == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "--known valve_dynamics:natural_hz=-3" in err[0]
    assert not bad.exists()


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    diag_command.add_arguments(parser)
    return parser.parse_args(argv)


def test_command_writes_both_files(runs, tmp_path, capsys):
    out = tmp_path / "new" / "dir"
    rc = diag_command.run(_parse([str(runs["spool"]), str(runs["clean"]), "--out", str(out)]))
    assert rc == 0
    captured = capsys.readouterr()
    assert "verdict: valve_dynamics" in captured.out
    assert "candidate" in captured.err  # progress
    doc = json.loads((out / "diagnosis.json").read_text())
    _check_document(doc, ["spool.csv", "clean.csv"])
    page = (out / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count("data:image/png;base64,") >= 4
    assert "http://" not in page and "https://" not in page and "<script" not in page  # offline
    assert sorted(p.name for p in out.iterdir()) == ["diagnosis.json", "report.html"]


# --------------------------------------------------------------------------- bad input


def _bad_copy(src: Path, dst: Path, columns=None, meta=None) -> Path:
    run = read_run(src)
    cols = dict(run.columns) if columns is None else columns(dict(run.columns))
    m = dict(run.meta) if meta is None else meta(dict(run.meta))
    write_run(dst, cols, m)
    return dst


def _edit_text(src: Path, dst: Path, csv_edit=None, json_edit=None) -> Path:
    text = src.read_text()
    side = src.with_suffix(".json").read_text()
    dst.write_text(csv_edit(text) if csv_edit else text)
    dst.with_suffix(".json").write_text(json_edit(side) if json_edit else side)
    return dst


def _swap_times(text: str) -> str:
    lines = text.split("\n")
    lines[100], lines[101] = lines[101], lines[100]
    return "\n".join(lines)


def _drop_column(text: str, k: int = 5) -> str:
    rows = [line.split(",") for line in text.split("\n") if line]
    return "\n".join(",".join(f for c, f in enumerate(row) if c != k) for row in rows) + "\n"


def _wrong_format(s, d):
    return _edit_text(s, d, json_edit=lambda t: t.replace("pneumatic-arm-log/1", "pneumatic-arm-log/2"))


def _missing_column(s, d):
    return _edit_text(s, d, csv_edit=_drop_column)


def _non_monotonic(s, d):
    return _edit_text(s, d, csv_edit=_swap_times)


def _too_short(s, d):
    return _bad_copy(s, d, columns=lambda c: {k: v[:400] for k, v in c.items()})


def _rate_mismatch(s, d):
    return _bad_copy(s, d, meta=lambda m: {**m, "sample_rate_hz": 1000.0})


def _locked_moves(s, d):
    return _bad_copy(s, d, columns=lambda c: {**c, "q2": c["q2"] + np.linspace(0, 0.3, len(c["q2"]))})


def _unknown_robot(s, d):
    return _bad_copy(s, d, meta=lambda m: {**m, "robot": "other_arm"})


def _missing_sidecar(s, d):
    _edit_text(s, d)
    d.with_suffix(".json").unlink()
    return d


BAD = {
    "wrong format": (_wrong_format, "format"),
    "missing column": (_missing_column, "missing required column"),
    "non-monotonic time": (_non_monotonic, "strictly increasing"),
    "too short": (_too_short, "too short"),
    "rate mismatch": (_rate_mismatch, "sample_rate_hz"),
    "locked joint moves": (_locked_moves, "locked_joints"),
    "unknown robot": (_unknown_robot, "robot"),
    "missing sidecar": (_missing_sidecar, "sidecar"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(case, runs, tmp_path, capsys):
    make, needle = BAD[case]
    bad = make(runs["clean"], tmp_path / "bad.csv")
    out = tmp_path / "out"
    rc = diag_command.run(_parse([str(runs["clean"]), str(bad), "--out", str(out)]))
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len([line for line in err if line.startswith("error:")]) == 1
    line = err[-1]
    assert line.startswith("error: ") and "bad." in line and needle in line, line
    assert not out.exists()


def test_valve_test_sidecar_must_match_its_current(tmp_path, capsys):
    res, meta = ex.run_valve_test("valve_fill", ex.ValveTestSettings(joint=2, current_ma=6.0, duration_s=2.5), ex.PlantSettings())
    path = _write(res, meta, tmp_path / "fill.csv")
    rc = diag_command.run(_parse([str(path), "--out", str(tmp_path / "ok")]))
    assert rc == 0
    capsys.readouterr()
    wrong = _bad_copy(path, tmp_path / "fill_bad.csv", meta=lambda m: {**m, "valve_test": {**m["valve_test"], "current_ma": 3.0}})
    rc = diag_command.run(_parse([str(wrong), "--out", str(tmp_path / "no")]))
    assert rc == 2 and "valve_test.current_ma" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


def test_a_small_file_spanning_a_long_time_is_refused_before_resampling(runs, tmp_path, capsys):
    """Issue 13 item 1: a few hundred kB whose last t is 2000 s would make a grid of a million
    samples; it is refused with one line, exit status 2, nothing written, little memory used."""
    import tracemalloc

    from lab.diagnosis.data import MAX_GRID_SAMPLES

    def stretch(c):
        t = np.array(c["t"], dtype=float)
        t[-1] = 2000.0
        return {**c, "t": t}

    long = _bad_copy(runs["clean"], tmp_path / "long.csv", columns=stretch)
    assert long.stat().st_size < 1_000_000
    tracemalloc.start()
    with pytest.raises(DiagnosisInputError, match="grid") as err:
        load_run(long)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 30e6, peak  # the run's own columns, not a million-sample grid
    assert str(MAX_GRID_SAMPLES) in str(err.value) and "2000" in str(err.value)
    out = tmp_path / "out"
    rc = diag_command.run(_parse([str(long), "--out", str(out)]))
    assert rc == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "long.csv" in lines[0] and "limit" in lines[0]
    assert not out.exists()


# --------------------------------------------------------------------------- any data a user has


def test_a_dashboard_recording_zip_is_diagnosed_as_it_is(tmp_path, capsys):
    from lab.dashboard.engine import Engine
    from lab.dashboard.settings import Settings

    engine = Engine(Settings(mode="torque_sine", valve_dynamics=False, friction=False))
    engine.advance(2000)  # 4 s at 500 Hz
    rec = tmp_path / "recording.zip"
    rec.write_bytes(engine.recording_zip())
    doc = diagnose([rec])
    names = ["recording.zip:nonlinear.csv", "recording.zip:proportional.csv"]
    _check_document(doc, names)
    split = doc["fitted_and_held_out"]
    assert [s["run"] for s in split] == names and all(s["fitted_s"][1] == s["held_out_s"][0] > 2.0 for s in split)
    assert doc["verdict"]["effect"] == "none", doc["verdict"]  # the ideal plant: nothing to find
    # a zip whose run breaks LOG_FORMAT.md is named with its member; nothing is written
    import zipfile

    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(rec) as z, zipfile.ZipFile(bad, "w") as out:
        for m in z.namelist():
            data = z.read(m)
            out.writestr(m, data.replace(b"pneumatic-arm-log/1", b"other/1") if m == "proportional.json" else data)
    rc = diag_command.run(_parse([str(bad), "--out", str(tmp_path / "no")]))
    assert rc == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "bad.zip:proportional" in err[0], err
    assert not (tmp_path / "no").exists()


def test_a_single_hybrid_force_run_is_diagnosed_with_its_tip_force(tmp_path):
    from lab.sim import motion_experiments as mx

    res, meta = mx.run_hybrid_force(mx.HybridSettings(duration_s=5.0), ex.PlantSettings(), 5)
    doc = diagnose([_write(res, meta, tmp_path / "press.csv")])
    _check_document(doc, ["press.csv"])
    assert doc["fitted_and_held_out"][0]["levels"] == ["chamber", "rigid_body", "tip_force"]
    assert doc["gap"]["by_subsystem"]["tip_force"] is not None
    assert doc["verdict"]["effect"] == "none", doc["verdict"]
    assert "contact_samples" in doc["coverage"]["exercised"] and doc["coverage"]["exercised"]["contact_samples"] > 0


def test_runs_whose_time_stamps_round_to_other_window_strides_are_batched_apart(runs, tmp_path):
    """A dashboard recording starts mid-run: its times ``t - t[0]`` carry rounding (median step
    0.00199999999999978 s at 500 Hz), so STRIDE_S / dt rounds to 13 samples where an exact 2 ms
    grid rounds 12.5 to 12. Simulated in one batch with such a run, the other's windows started
    off their stride (the lesson 5 recordings were diagnosed 'leakage' with no leak in the plant)."""
    run = read_run(runs["clean"])
    shifted = {k: np.asarray(v) for k, v in run.columns.items()}
    shifted["t"] = (shifted["t"] + 4.0) - 4.0
    other = tmp_path / "recorded_mid_run.csv"
    write_run(other, shifted, run.meta)
    params = load_params()
    alone = Bundle([load_run(other)], params)
    together = Bundle([load_run(runs["clean"]), load_run(other)], params)
    strides = [int(np.diff(c.starts[:2])[0]) for c in together.chambers]
    assert strides == [12, 13]  # the premise: one rate, two strides
    np.testing.assert_allclose(together.base_errors[1], alone.base_errors[0], rtol=0, atol=1e-6)
    assert together.gaps(together.base.sse, together.base_rigid)["total"] < 0.01


# --------------------------------------------------------------------------- the compiled windows


def test_compiled_window_sums_are_numpys_to_the_last_bit():
    from lab.diagnosis.chamber import _pairwise_sum

    x = np.random.default_rng(7).standard_normal(2000) ** 2 * 1e6
    for n in (0, 1, 7, 8, 9, 120, 127, 128, 129, 250, 251, 1000, 2000):
        assert _pairwise_sum(x, n) == np.sum(x[:n]), n


def test_compiled_windows_follow_the_midpoint_rule_of_the_valve_law(runs):
    """Window errors of ChamberBatch against a plain loop over the model's rate, (6)-(7) with the
    valve law (15)-(16) of ValveSet.flows: midpoint steps, the row's current held; the sums of
    squares are numpy's of the errors, bit for bit."""
    b = Bundle([load_run(runs["clean"])], load_params())
    c = b.chambers[0]
    (errors,), (sse,) = b.batches[0][0].errors([{}], [c.p_anchor[c.starts]])
    assert np.array_equal(sse, np.sum(errors * errors, axis=2))
    assert np.array_equal(errors, b.base_errors[0]) and np.any(errors != 0.0)
    k, dt = c.k, c.dt
    lo, hi = c.band

    def rate(p, r, v, dv):
        ua, ub = c.valves.flows(c.i[r], p[:3], p[3:], c.ps_nom, lo, hi)
        return ((k - 1.0) * np.concatenate([ua, ub]) - k * p * dv) / v

    for w in (0, len(c.starts) // 2, len(c.starts) - 1):
        p = c.p_anchor[c.starts[w]].copy()
        for m in range(c.n_h):
            r = c.starts[w] + m
            half = p + 0.5 * dt * rate(p, r, c.v[r], c.dv[r])
            p = p + dt * rate(half, r, c.v_mid[r], c.dv_mid[r])
            np.testing.assert_allclose(errors[w, :, m], c.p[r + 1] - p, rtol=0, atol=1e-4)


def test_compiled_noise_weights_are_numpys_sums_in_numpys_order(runs):
    """The test weights of Bundle.chamber_result equal the numpy sums they replace, bit for bit."""
    b = Bundle([load_run(runs["clean"])], load_params())
    c, e0, phi = b.chambers[0], b.base_errors[0], b.phi[0]
    e1 = b.chamber_errors([{}], p0=[c.p_anchor[c.starts] + 300.0])[0]
    delta = np.where(c.held[:, None, None], e0 - e1, 0.0)
    expected = np.zeros((c.n, 6))
    for m in range(c.n_h):
        expected[c.starts + 1 + m] += delta[:, :, m]
    anchor = np.sum(phi * delta, axis=2)
    for off, a in zip(*c.kernel):
        np.add.at(expected, c.starts + off, -a * anchor)
    from lab.diagnosis.chamber import window_noise_weights

    w = np.zeros((c.n, 6))
    window_noise_weights(e0, e1, phi, c.held, c.starts, *c.kernel, w)
    assert np.array_equal(w, expected) and np.any(w != 0.0)


# --------------------------------------------------------------------------- found but too small, nowhere


def test_an_effect_detected_but_too_small_is_not_called_unexercised():
    """A leak the held-out test passes (z 18.6) that removes nothing of the gap: 'too small to
    matter', not 'runs too short to show' (the new user's case); a significant or weakly tested
    one is not listed."""
    from lab.diagnosis import core

    def entry(effect, z, shrink, significant=False):
        return {"effect": effect, "joints": [2], "z": z, "shrink": shrink, "gap_before": 5.6e-4, "significant": significant}

    entries = [entry("leakage", 18.6, 0.0), entry("delay", 3.9, 0.01), entry("payload", None, 0.0)]
    entries.append(entry("friction", 9.0, 0.9, significant=True))
    small = core._too_small(entries, chosen=set())
    assert [s["effect"] for s in small] == ["leakage"]
    assert "(z 18.6)" in small[0]["reason"] and "removes 0 % of the gap (0.00056)" in small[0]["reason"]
    joint_size = core._too_small([entry("leakage", 15.8, 0.08)], chosen=set())[0]["reason"]  # total shrink enough
    assert "on no joint does it remove 20 % of the joint's own gap" in joint_size
    assert core._too_small(entries, chosen={"leakage"}) == []
    assert core._same_effect({"effect": "leakage", "reason": "runs too short"}, small)
    assert not core._same_effect({"effect": "leakage", "joints": [1, 3], "reason": "..."}, small)
    assert not core._same_effect({"effect": "delay", "reason": "..."}, small)
    doc = {
        "nominal": {"model": "m", "known": []},
        "gap": {"total": 5.6e-4, "by_subsystem": {"valve_flow": 0.0}},
        "validation": "held out",
        "where": {"subsystem": None, "joints": [], "band_hz": None, "condition": None, "note": "no notable departure"},
        "candidates": [],
        "verdict": {"effect": "none", "effects": [], "not_exercised": [], "too_small": small},
    }
    lines = diag_command.summary_lines(doc)
    assert "  where: no notable departure" in lines
    from lab.dashboard.diagnose_panel import _where  # the dashboard's Diagnose tab says the same

    assert _where({**doc["where"], "subsystem": "rigid_body"}) == "No notable departure"
    assert _where({"subsystem": "chamber", "joints": [1], "band_hz": [3.0, 20.0], "condition": None}) == (
        "chamber, joint 1, 3-20 Hz"
    )
    assert any(line.startswith("  too small to matter: leakage") for line in lines)


def test_a_gap_below_the_floor_is_not_located_unless_an_effect_was_found():
    from lab.diagnosis import where

    tiny = {"by_subsystem": {"valve_flow": 0.0, "chamber": 0.0, "rigid_body": 5.6e-4, "tip_force": None}, "by_joint": {}}
    loc = where.locate(None, tiny, found=False)  # decided before the bundle is looked at
    assert loc["subsystem"] == "rigid_body" and loc["joints"] == [] and loc["band_hz"] is None
    assert "rigid_body's 0.00056" in loc["note"] and f"{where.MIN_GAP:g}" in loc["note"]
