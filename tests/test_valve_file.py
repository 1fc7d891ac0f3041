"""Tests of lab.valve_file: valve.json (pneumatic-valve/1, DIAGNOSIS.md) read, written, loaded
into RobotParams, and every kind of bad file rejected with a message naming the file and key."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from lab.errors import ParameterError
from lab.identify import identify
from lab.logs import read_run, write_run
from lab.params import load_params
from lab.sim import experiments as ex
from lab.valve_file import FORMAT, load_valve_file, read_valve_file, write_valve_file

BASE = load_params()
V = BASE.valves[0]

DOC = {
    "format": "pneumatic-valve/1",
    "joints": {
        "1": {
            "a": {"fill": {"poly_w": [1630.0, 5.2e-4, -3.3e-9]}, "exhaust": {"poly_w": [-354.0, 3.6e-3, -1.4e-9]}},
            "b": {"fill": {"poly_w": [1550.0, 4.9e-4, -3.1e-9]}},
            "gamma": 0.12,
            "orifice_area_m2_per_ma": 3.0e-7,
        },
        "3": {"b": {"exhaust": {"poly_w": [-330.0, 3.4e-3, -1.3e-9]}}},
    },
}


def write_json(path, doc) -> None:
    path.write_text(json.dumps(doc))


def test_round_trip(tmp_path):
    path = tmp_path / "valve.json"
    write_valve_file(path, DOC)
    assert json.loads(path.read_text()) == DOC
    extra = {**DOC, "validation": {"method": "x", "joints": {}}, "uncertainty": {"level": 0.95}}
    write_valve_file(path, extra)
    assert json.loads(path.read_text()) == extra
    data = load_valve_file(path)
    assert data[1]["paths"][("a", "fill")] == (1630.0, 5.2e-4, -3.3e-9)
    assert data[1]["gamma"] == 0.12 and data[3]["gamma"] is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["valve.json"]  # no temporary left


def test_read_into_robot_params(tmp_path):
    path = tmp_path / "valve.json"
    write_valve_file(path, DOC)
    p = read_valve_file(path, BASE)
    v1, v2, v3 = p.valves
    assert v1.fill_a_w == (1630.0, 5.2e-4, -3.3e-9) and v1.exhaust_a_w == (-354.0, 3.6e-3, -1.4e-9)
    assert v1.fill_b_w == (1550.0, 4.9e-4, -3.1e-9)
    assert v1.exhaust_b_w == V.exhaust_b_w  # a path with no runs keeps the datasheet's
    assert v1.gamma == 0.12 and v3.gamma == V.gamma
    assert v2 == V  # a joint left out is untouched
    assert v3.exhaust_b_w == (-330.0, 3.4e-3, -1.3e-9) and v3.fill_a_w == V.fill_a_w
    assert p.cylinders == BASE.cylinders and p.air == BASE.air and len(p.valves) == 3
    assert BASE.valves[0] == V  # the base is not modified


def fill_trace(params, seed=0) -> np.ndarray:
    s = ex.ValveTestSettings(joint=1, chamber="a", current_ma=6.0, duration_s=2.0)
    ps = ex.PlantSettings(sensor_noise=False)
    plant = ex.make_plant(ps, ex.ALL_JOINTS, params)
    q = ex.mid_stroke_q(params)
    q[0] = params.cylinders[0].q_b_end_rad
    x0 = plant.initial_state(q, [101325.0, 4e5, 4e5], [101325.0, 4e5, 4e5])
    sim = ex.make_simulator(plant, ps, seed)
    return sim.run(x0, s.duration_s, lambda m: ([6.0, 0.0, 0.0], [])).columns["pa1"]


def test_a_fill_with_the_loaded_surfaces_matches_the_original(tmp_path):
    # the datasheet's own surfaces written and read back: the same run, bit for bit
    doc = {"format": FORMAT, "joints": {"1": {"a": {"fill": {"poly_w": list(V.fill_a_w)}}, "gamma": V.gamma}}}
    write_valve_file(tmp_path / "same.json", doc)
    assert np.array_equal(fill_trace(read_valve_file(tmp_path / "same.json", BASE)), fill_trace(BASE))
    # surfaces identified from three simulated fills: the same run within 0.5 % of the span
    runs = []
    for n, i in enumerate((3.0, 6.0, 10.0)):
        result, meta = ex.run_valve_test("valve_fill", ex.ValveTestSettings(1, "a", i, 3.0), ex.PlantSettings(), n)
        write_run(tmp_path / f"fill{n}.csv", result.columns, meta)
        runs.append(read_run(tmp_path / f"fill{n}.csv"))
    write_valve_file(tmp_path / "valve.json", identify(runs).valve_document())
    loaded = read_valve_file(tmp_path / "valve.json", BASE)
    assert loaded.valves[0].fill_a_w != V.fill_a_w
    diff = np.max(np.abs(fill_trace(loaded) - fill_trace(BASE)))
    assert diff < 0.005 * (790825.0 - 101325.0)


def mutate(path: tuple, value):
    doc = copy.deepcopy(DOC)
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


BAD = [
    (mutate(("format",), "pneumatic-valve/2"), "'format'"),
    (mutate(("format",), KeyError), "'format'"),
    (mutate(("joints",), KeyError), "'joints'"),
    (mutate(("joints",), [1, 2]), "'joints'"),
    ({**DOC, "extra": 1}, "'extra'"),
    ({"format": FORMAT, "joints": {"4": {}}}, "'joints.4'"),
    ({"format": FORMAT, "joints": {"0": {}}}, "'joints.0'"),
    ({"format": FORMAT, "joints": {"01": {}}}, "'joints.01'"),
    ({"format": FORMAT, "joints": {"1": []}}, "'joints.1'"),
    (mutate(("joints", "1", "c"), {}), "'joints.1.c'"),
    (mutate(("joints", "1", "a", "exhuast"), {"poly_w": [1, 2, 3]}), "'joints.1.a.exhuast'"),
    (mutate(("joints", "1", "a", "fill", "poly"), [1, 2, 3]), "'joints.1.a.fill.poly'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1630.0, 5.2e-4]), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1630.0, 5.2e-4, -3e-9, 0.0]), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1630.0, "5.2e-4", -3e-9]), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1630.0, True, -3e-9]), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1630.0, None, -3e-9]), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), 1630.0), "'joints.1.a.fill.poly_w'"),
    (mutate(("joints", "1", "a", "fill"), KeyError), None),  # fine: a path may be left out
    (mutate(("joints", "1", "b", "fill"), {}), "'joints.1.b.fill.poly_w'"),
    (mutate(("joints", "1", "gamma"), 1.0), "'joints.1.gamma'"),
    (mutate(("joints", "1", "gamma"), -1.0), "'joints.1.gamma'"),
    (mutate(("joints", "1", "gamma"), -0.5), None),  # fine: h(s) is monotone for |gamma| < 1
    (mutate(("joints", "1", "gamma"), "0.15"), "'joints.1.gamma'"),
    (mutate(("joints", "1", "gamma"), None), "'joints.1.gamma'"),
    (mutate(("joints", "1", "orifice_area_m2_per_ma"), 0.0), "'joints.1.orifice_area_m2_per_ma'"),
    (mutate(("joints", "1", "orifice_area_m2_per_ma"), None), "'joints.1.orifice_area_m2_per_ma'"),
    (mutate(("joints", "1", "orifice_area_m2_per_ma"), -3e-7), "'joints.1.orifice_area_m2_per_ma'"),
    (mutate(("joints", "1", "a", "fill", "poly_w"), [-10.0, 0.0, 0.0]), "'joints.1.a.fill.poly_w'"),  # no flow at P_atm
    (mutate(("joints", "3", "b", "exhaust", "poly_w"), [0.0, 0.0, -1e-12]), "'joints.3.b.exhaust.poly_w'"),
    # issue 12's fitted surfaces: 434 W of fill at the supply, 148 W of exhaust at atmosphere
    (mutate(("joints", "1", "a", "fill", "poly_w"), [1056.5, 2.433e-3, -4.0714e-9]), "past the supply"),
    (mutate(("joints", "1", "a", "exhaust", "poly_w"), [-60.42, 2.0995e-3, -3.99e-10]), "below atmosphere"),
    ({**DOC, "validation": [1]}, "'validation'"),
    ({**DOC, "uncertainty": {"level": 0.95}}, None),  # fine: what identify-valve measured, kept as it is
]


@pytest.mark.parametrize("doc, key", BAD)
def test_bad_valve_files_are_rejected(tmp_path, doc, key):
    path = tmp_path / "valve.json"
    write_json(path, doc)
    if key is None:
        read_valve_file(path, BASE)
        return
    with pytest.raises(ParameterError) as e:
        read_valve_file(path, BASE)
    msg = str(e.value)
    assert str(path) in msg and key in msg and "\n" not in msg


@pytest.mark.parametrize(
    "text, problem",
    [
        ('{"format": "pneumatic-valve/1", "format": "pneumatic-valve/1", "joints": {}}', "duplicate key 'format'"),
        ('{"format": "pneumatic-valve/1", "joints": {"1": {"gamma": NaN}}}', "NaN"),
        ('{"format": "pneumatic-valve/1", "joints": {"1": {"gamma": Infinity}}}', "Infinity"),
        ('{"format": "pneumatic-valve/1", "joints": {', "invalid JSON at line 1"),
        ("[1, 2, 3]", "JSON object"),
    ],
)
def test_bad_json_is_rejected(tmp_path, text, problem):
    path = tmp_path / "valve.json"
    path.write_text(text)
    with pytest.raises(ParameterError, match=problem) as e:
        load_valve_file(path)
    assert str(path) in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="valve file not found") as e:
        read_valve_file(tmp_path / "nope.json", BASE)
    assert "nope.json" in str(e.value)


def test_write_checks_first_and_is_atomic(tmp_path):
    path = tmp_path / "valve.json"
    write_valve_file(path, DOC)
    before = path.read_text()
    bad = mutate(("joints", "1", "gamma"), 2.0)
    with pytest.raises(ParameterError, match=r"valve.json \(not written\).*'joints.1.gamma'"):
        write_valve_file(path, bad)
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["valve.json"]
    with pytest.raises(ParameterError, match="does not exist"):
        write_valve_file(tmp_path / "no" / "valve.json", DOC)
    # numpy floats are written as plain JSON numbers
    doc = mutate(("joints", "1", "gamma"), np.float32(0.25))
    write_valve_file(path, doc)
    assert json.loads(path.read_text())["joints"]["1"]["gamma"] == 0.25


def test_identified_document_loads(tmp_path):
    """A document without gamma keeps the base's gamma; one joint entry may be empty."""
    doc = {"format": FORMAT, "joints": {"2": {}}}
    write_valve_file(tmp_path / "v.json", doc)
    assert read_valve_file(tmp_path / "v.json", BASE) == BASE
