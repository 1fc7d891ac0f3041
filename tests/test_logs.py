"""Tests of lab.logs: the LOG_FORMAT.md reader and writer."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lab import logs
from lab.errors import LogFormatError
from lab.logs import (
    EXPERIMENTS,
    FORMAT,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    Run,
    read_run,
    write_run,
)

VALIDATOR = Path(__file__).resolve().parents[1].parent / "shared" / "tools" / "validate_log.py"
META = {
    "format": FORMAT,
    "robot": "pneumatic_3r",
    "experiment": "torque_sine",
    "sample_rate_hz": 500.0,
}
N = 6


def good_columns(n: int = N) -> dict[str, np.ndarray]:
    """A plausible run: required columns, then ps and fz."""
    rng = np.random.default_rng(1)
    cols = {"t": np.arange(n) / 500.0}
    for j in (1, 2, 3):
        cols[f"q{j}"] = rng.normal(size=n)
    for j in (1, 2, 3):
        cols[f"pa{j}"] = 3e5 + 1e4 * rng.normal(size=n)
    for j in (1, 2, 3):
        cols[f"pb{j}"] = 4e5 + 1e4 * rng.normal(size=n)
    for j in (1, 2, 3):
        cols[f"i{j}"] = rng.uniform(-9.9976, 9.9976, size=n)
    cols["ps"] = np.full(n, 790825.0)
    cols["fz"] = rng.normal(size=n)
    return cols


def csv_text(cols: dict[str, np.ndarray]) -> str:
    names = list(cols)
    rows = [",".join(repr(float(cols[c][k])) for c in names) for k in range(len(next(iter(cols.values()))))]
    return "\n".join([",".join(names), *rows]) + "\n"


def put(tmp_path: Path, text: str | bytes, meta=META, name: str = "run") -> Path:
    """Write a CSV and (unless meta is None) its sidecar, as raw text."""
    path = tmp_path / f"{name}.csv"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_bytes(text.encode())
    if meta is not None:
        side = meta if isinstance(meta, str) else json.dumps(meta, indent=2)
        path.with_suffix(".json").write_bytes(side.encode())
    return path


def lines_of(cols=None) -> list[str]:
    return csv_text(cols or good_columns()).splitlines()


def with_line(k: int, line: str) -> str:
    """The good CSV with line k (1 = header) replaced."""
    ls = lines_of()
    ls[k - 1] = line
    return "\n".join(ls) + "\n"


def insert_line(k: int, line: str) -> str:
    """The good CSV with ``line`` inserted so that it becomes line k."""
    ls = lines_of()
    ls.insert(k - 1, line)
    return "\n".join(ls) + "\n"


def with_field(k: int, column: str, field: str) -> str:
    """The good CSV with one field of line k replaced by raw text."""
    ls = lines_of()
    names = ls[0].split(",")
    fields = ls[k - 1].split(",")
    fields[names.index(column)] = field
    ls[k - 1] = ",".join(fields)
    return "\n".join(ls) + "\n"


def meta_with(**changes) -> dict:
    m = dict(META)
    for key, value in changes.items():
        if value is ...:
            m.pop(key, None)
        else:
            m[key] = value
    return m


GOOD = csv_text(good_columns())
VALVE = {
    "experiment": "valve_fill",
    "valve_test": {"joint": 1, "chamber": "a", "current_ma": 6.0},
}


# ------------------------------------------------------------------------ good files


def test_round_trip(tmp_path):
    cols = good_columns()
    cols["extra_signal"] = np.linspace(-1e-7, 1e12, N)
    meta = {
        "robot": "pneumatic_3r",
        "experiment": "free",
        "sample_rate_hz": 500,
        "mine": [1],
    }
    write_run(tmp_path / "run.csv", cols, meta)
    run = read_run(tmp_path / "run.csv")
    assert isinstance(run, Run) and run.csv_path == tmp_path / "run.csv"
    assert list(run.columns) == list(cols)
    for name, values in cols.items():
        np.testing.assert_array_equal(run[name], values)  # repr is exact
        assert run[name].dtype == np.float64
    assert run.meta == {
        "format": FORMAT,
        **meta,
        "locked_joints": [],
        "supply_pressure_pa": 790825.0,
        "ambient": {"p_atm_pa": 101325.0, "T_K": 293.15},
        "contact": None,
    }
    assert run.n_samples == N and run.robot == "pneumatic_3r" and run.experiment == "free"
    np.testing.assert_array_equal(run.t, cols["t"])
    for prop, prefix in (("q", "q"), ("pa", "pa"), ("pb", "pb"), ("i_ma", "i")):
        expected = np.column_stack([cols[f"{prefix}{j}"] for j in (1, 2, 3)])
        np.testing.assert_array_equal(getattr(run, prop), expected)
    assert run.has("ps") and not run.has("fx")
    with pytest.raises(KeyError, match="fx"):
        run["fx"]


def test_writer_layout(tmp_path):
    """Required columns first in canonical order, then the rest as given; sidecar order
    kept, format forced first, indent 2."""
    cols = good_columns()
    cols["zz"] = np.ones(N)
    shuffled = {k: cols[k] for k in ["fz", "i3", "t", "zz", "q1", "ps"]}
    shuffled.update({k: v for k, v in cols.items() if k not in shuffled})
    meta = {
        "sample_rate_hz": 100.0,
        "experiment": "free",
        "robot": "x",
        "format": "old",
    }
    write_run(tmp_path / "run.csv", shuffled, meta)
    header = (tmp_path / "run.csv").read_text().splitlines()[0].split(",")
    assert header == list(REQUIRED_COLUMNS) + ["fz", "zz", "ps"]
    side = (tmp_path / "run.json").read_text()
    assert list(json.loads(side)) == ["format", "sample_rate_hz", "experiment", "robot", "csv_sha256"]
    assert json.loads(side)["format"] == FORMAT and side.startswith('{\n  "format"')


def test_unknown_columns_kept_and_column_order_free(tmp_path):
    cols = good_columns()
    cols["my_temp_k"] = np.full(N, 300.0)
    names = list(cols)
    np.random.default_rng(3).shuffle(names)
    path = put(tmp_path, csv_text({n: cols[n] for n in names}))
    run = read_run(path)
    assert list(run.columns) == names
    for n in names:
        np.testing.assert_array_equal(run[n], cols[n])


def test_crlf_and_missing_final_newline(tmp_path):
    text = csv_text(good_columns())
    run = read_run(put(tmp_path, text.replace("\n", "\r\n"), name="crlf"))
    assert run.n_samples == N
    run = read_run(put(tmp_path, text.rstrip("\n"), name="bare"))
    assert run.n_samples == N


def test_exponent_notation_and_nan_in_optional_columns(tmp_path):
    path = put(tmp_path, with_field(3, "q1", "1e-05"), name="e")
    assert read_run(path)["q1"][1] == 1e-05
    ls = lines_of()
    names = ls[0].split(",")
    f = ls[2].split(",")
    f[names.index("pa1")] = "3.5E+05"
    f[names.index("ps")] = "nan"
    f[names.index("fz")] = "-NaN"
    f[names.index("t")] = ".002"
    ls[2] = ",".join(f)
    run = read_run(put(tmp_path, "\n".join(ls) + "\n", name="n"))
    assert run["pa1"][1] == 3.5e5 and run["t"][1] == 0.002
    assert np.isnan(run["ps"][1]) and np.isnan(run["fz"][1])


def test_accepted_sidecar_variants(tmp_path):
    meta = meta_with(
        robot="colleague_arm_v2",
        locked_joints=[3, 1.0],
        supply_pressure_pa=600000,
        ambient={"T_K": 300.0, "humidity": 0.4},
        contact={"plane_z_m": -0.1, "normal": [0, 0, 1]},
        controller="anything at all",
        description="10 N·m sine",
        unknown_key={"kept": True},
        **VALVE,
    )
    # valve_test outside valve runs means nothing and is kept as it is
    other = read_run(put(tmp_path, GOOD, meta_with(valve_test=None), name="other"))
    assert other.meta["valve_test"] is None
    run = read_run(put(tmp_path, csv_text(good_columns()), meta))
    assert run.robot == "colleague_arm_v2"
    assert run.meta["locked_joints"] == [3, 1]
    assert run.meta["ambient"] == {"p_atm_pa": 101325.0, "T_K": 300.0, "humidity": 0.4}
    assert run.meta["unknown_key"] == {"kept": True}
    assert run.meta["valve_test"] == VALVE["valve_test"]
    for chamber, exp, i in (("b", "valve_fill", -6), ("a", "valve_exhaust", -0.5)):
        test = {"joint": 2.0, "chamber": chamber, "current_ma": i}
        m = meta_with(experiment=exp, valve_test=test)
        assert read_run(put(tmp_path, csv_text(good_columns()), m, name=chamber)).meta["valve_test"]["joint"] == 2


def test_unicode_digits_rejected(tmp_path):
    with pytest.raises(LogFormatError, match="column 'q1'"):
        read_run(put(tmp_path, with_field(3, "q1", "\u0663")))


def test_limits_are_inclusive_where_the_page_says(tmp_path):
    cols = good_columns()
    cols["i1"][0], cols["i2"][1] = 10.001, -10.001
    cols["pa1"][0] = 300000.0
    assert read_run(put(tmp_path, csv_text(cols))).n_samples == N


# ------------------------------------------------------------------------- bad files

BAD_SIDECARS = {
    "invalid_json": (
        '{\n  "format": "pneumatic-arm-log/1",\n  "robot": ,\n}',
        "line 3",
    ),
    "not_an_object": ("[1, 2]", "JSON object"),
    "json_bom": ("\ufeff" + json.dumps(META), "byte-order mark"),
    "json_nan": (json.dumps(META)[:-1] + ', "x": NaN}', "NaN"),
    "duplicate_key": (json.dumps(META)[:-1] + ', "robot": "y"}', "'robot'"),
    "wrong_format": (meta_with(format="pneumatic-arm-log/2"), "'format'"),
    "format_not_string": (meta_with(format=1), "'format'"),
    **{f"missing_{k}": (meta_with(**{k: ...}), f"'{k}'") for k in META},
    "robot_empty": (meta_with(robot=""), "'robot'"),
    "robot_number": (meta_with(robot=3), "'robot'"),
    "bad_experiment": (meta_with(experiment="fill"), "'experiment'"),
    "rate_string": (meta_with(sample_rate_hz="500"), "'sample_rate_hz'"),
    "rate_zero": (meta_with(sample_rate_hz=0), "'sample_rate_hz'"),
    "rate_negative": (meta_with(sample_rate_hz=-500.0), "'sample_rate_hz'"),
    "rate_bool": (meta_with(sample_rate_hz=True), "'sample_rate_hz'"),
    "rate_inf": (
        json.dumps(meta_with(sample_rate_hz=1)).replace(": 1", ": 1e999"),
        "rate",
    ),
    "joints_out_of_range": (meta_with(locked_joints=[4]), "'locked_joints'"),
    "joints_zero": (meta_with(locked_joints=[0, 1]), "'locked_joints'"),
    "joints_repeated": (meta_with(locked_joints=[1, 1]), "'locked_joints'"),
    "joints_bool": (meta_with(locked_joints=[True]), "'locked_joints'"),
    "joints_fraction": (meta_with(locked_joints=[1.5]), "'locked_joints'"),
    "joints_not_list": (meta_with(locked_joints=1), "'locked_joints'"),
    "supply_gauge": (
        meta_with(supply_pressure_pa=689500.0 - 790825.0),
        "supply_pressure_pa",
    ),
    "supply_bar": (meta_with(supply_pressure_pa=7.9), "gauge"),
    "supply_string": (meta_with(supply_pressure_pa="790825"), "supply_pressure_pa"),
    "ambient_not_object": (meta_with(ambient=101325.0), "'ambient'"),
    "ambient_gauge": (meta_with(ambient={"p_atm_pa": 0.0}), "ambient.p_atm_pa"),
    "ambient_zero_kelvin": (meta_with(ambient={"T_K": 0}), "ambient.T_K"),
    "contact_string": (meta_with(contact="table"), "'contact'"),
    "contact_no_plane": (meta_with(contact={"normal": [0, 0, 1]}), "contact.plane_z_m"),
    "contact_zero_normal": (
        meta_with(contact={"plane_z_m": 0.0, "normal": [0, 0, 0]}),
        "contact.normal",
    ),
    "contact_short_normal": (
        meta_with(contact={"plane_z_m": 0.0, "normal": [0, 1]}),
        "contact.normal",
    ),
    "description_not_string": (meta_with(description=["x"]), "'description'"),
    "valve_test_missing": (meta_with(experiment="valve_exhaust"), "'valve_test'"),
    "valve_test_not_object": (meta_with(**{**VALVE, "valve_test": 6}), "'valve_test'"),
    **{
        f"valve_test_{name}": (
            meta_with(**{**VALVE, "valve_test": {**VALVE["valve_test"], **bad}}),
            key,
        )
        for name, bad, key in (
            ("joint_4", {"joint": 4}, "valve_test.joint"),
            ("no_joint", {"joint": None}, "valve_test.joint"),
            ("chamber_A", {"chamber": "A"}, "valve_test.chamber"),
            ("current_zero", {"current_ma": 0.0}, "valve_test.current_ma"),
            ("current_12", {"current_ma": 12.0}, "valve_test.current_ma"),
            ("fill_a_negative", {"current_ma": -6.0}, "positive"),
            ("fill_b_positive", {"chamber": "b"}, "negative"),
        )
    },
    "exhaust_a_positive": (
        meta_with(experiment="valve_exhaust", valve_test=VALVE["valve_test"]),
        "negative",
    ),
}


@pytest.mark.parametrize("meta,needle", BAD_SIDECARS.values(), ids=BAD_SIDECARS.keys())
def test_bad_sidecar(tmp_path, meta, needle):
    path = put(tmp_path, GOOD, meta)
    with pytest.raises(LogFormatError) as err:
        read_run(path)
    msg = str(err.value)
    assert "run.json" in msg and needle in msg and "\n" not in msg


def test_missing_sidecar(tmp_path):
    path = put(tmp_path, GOOD, meta=None)
    with pytest.raises(LogFormatError, match=r"run\.json: missing sidecar"):
        read_run(path)


def test_missing_csv(tmp_path):
    with pytest.raises(LogFormatError, match=r"nope\.csv: file not found"):
        read_run(tmp_path / "nope.csv")


def _drop_column(name: str) -> str:
    cols = good_columns()
    del cols[name]
    return csv_text(cols)


HEADER = lines_of()[0]
BAD_CSVS = {
    **{f"missing_{c}": (_drop_column(c), f"'{c}'") for c in REQUIRED_COLUMNS},
    "case_of_name": (GOOD.replace("pa2", "PA2", 1), "case-sensitive"),
    "duplicate_column": (
        with_line(1, HEADER.replace("fz", "q2")),
        "duplicate column 'q2'",
    ),
    "quoted_header": (with_line(1, HEADER.replace("fz", '"fz"')), "row 1"),
    "padded_name": (with_line(1, HEADER.replace("fz", " fz")), "' fz'"),
    "empty_name": (with_line(1, HEADER.replace(",fz", ",")), "column 15"),
    "comment_header": (with_line(1, "# " + HEADER), "row 1"),
    "comment_line": (insert_line(3, "# calibrated 2024-05-01"), "row 3: comment"),
    "ragged_row": (with_line(4, lines_of()[3] + ",1.0"), "row 4: 16 fields"),
    "short_row": (with_line(4, lines_of()[3].rsplit(",", 1)[0]), "row 4: 14 fields"),
    "word": (with_field(3, "q2", "abc"), "row 3, column 'q2'"),
    "hex": (with_field(3, "fz", "0x1f"), "row 3, column 'fz'"),
    "underscore": (with_field(3, "pa1", "300_000"), "row 3, column 'pa1'"),
    "space": (with_field(5, "i1", " 1.0"), "row 5, column 'i1'"),
    "quoted_field": (with_field(5, "i1", '"1.0"'), "row 5, column 'i1'"),
    "inf": (with_field(2, "fz", "inf"), "row 2, column 'fz'"),
    "minus_infinity": (with_field(2, "q1", "-Infinity"), "row 2, column 'q1'"),
    "overflow": (with_field(6, "fz", "1e400"), "row 6, column 'fz'"),
    "nan_required": (with_field(4, "pb3", "nan"), "row 4, column 'pb3'"),
    "nan_in_t": (with_field(4, "t", "NaN"), "row 4, column 't'"),
    "empty_field": (with_field(3, "q3", ""), "row 3, column 'q3': empty field"),
    "t_equal": (with_field(4, "t", repr(1 / 500.0)), "row 4, column 't'"),
    "t_decreasing": (with_field(3, "t", "-1"), "row 3, column 't'"),
    "gauge_zero": (with_field(5, "pa2", "0"), "row 5, column 'pa2'"),
    "gauge_2000": (with_field(5, "pb1", "2000"), "gauge"),
    "too_high": (with_field(5, "pb1", "1.5e6"), "row 5, column 'pb1'"),
    "ps_gauge": (with_field(6, "ps", "1.0"), "row 6, column 'ps'"),
    "current_high": (with_field(3, "i2", "10.5"), "row 3, column 'i2'"),
    "current_low": (with_field(7, "i3", "-11"), "row 7, column 'i3'"),
    "one_sample": ("\n".join(lines_of()[:2]) + "\n", "1 sample"),
    "header_only": (HEADER + "\n", "0 samples"),
    "empty_file": ("", "empty file"),
    "only_newline": ("\n", "row 1"),
    "blank_line_middle": (insert_line(4, ""), "row 4: empty line"),
    "blank_line_end": (GOOD + "\n", f"row {N + 2}: empty line"),
    "whitespace_line": (with_line(3, "   "), "row 3"),
    "csv_bom": ("\ufeff" + GOOD, "byte-order mark"),
    "not_utf8": (GOOD.encode().replace(b"fz", b"f\xe9z"), "UTF-8"),
}


@pytest.mark.parametrize("text,needle", BAD_CSVS.values(), ids=BAD_CSVS.keys())
def test_bad_csv(tmp_path, text, needle):
    path = put(tmp_path, text)
    with pytest.raises(LogFormatError) as err:
        read_run(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and needle in msg and "\n" not in msg


def test_reference_checker_accepts_the_fixture(tmp_path):
    """Sanity of the fixtures: the reference checker accepts the good file they spoil."""
    path = put(tmp_path, GOOD)
    assert subprocess.run([sys.executable, VALIDATOR, path], check=False).returncode == 0


# --------------------------------------------------------------------------- writing


def test_written_file_passes_reference_checker(tmp_path):
    cols = good_columns(50)
    cols["fx"] = np.full(50, np.nan)
    write_run(tmp_path / "w.csv", cols, META)
    res = subprocess.run(
        [sys.executable, VALIDATOR, tmp_path / "w.csv"],
        check=False,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def _bad_length():
    cols = good_columns()
    cols["q2"] = cols["q2"][:-1]
    return cols


def _nan_required():
    cols = good_columns()
    cols["pa1"][2] = np.nan
    return cols


def _inf_optional():
    cols = good_columns()
    cols["fz"][1] = np.inf
    return cols


def _missing_required():
    cols = good_columns()
    del cols["i3"]
    return cols


def _bad_name():
    return {**good_columns(), "a,b": np.zeros(N)}


def _two_dimensional():
    return {**good_columns(), "xyz": np.zeros((N, 3))}


BAD_WRITES = {
    "wrong_length": (_bad_length, META, "'q2'"),
    "nan_required": (_nan_required, META, "row 4, column 'pa1'"),
    "inf_optional": (_inf_optional, META, "row 3, column 'fz'"),
    "missing_required": (_missing_required, META, "'i3'"),
    "comma_in_name": (_bad_name, META, "'a,b'"),
    "two_dimensional": (_two_dimensional, META, "'xyz'"),
    "gauge": (lambda: {**good_columns(), "pb2": np.zeros(N)}, META, "'pb2'"),
    "bad_experiment": (good_columns, meta_with(experiment="x"), "'experiment'"),
    "valve_without_test": (
        good_columns,
        meta_with(experiment="valve_fill"),
        "'valve_test'",
    ),
    "nan_in_meta": (
        good_columns,
        meta_with(controller={"k": float("nan")}),
        "controller.k",
    ),
    "object_in_meta": (good_columns, meta_with(controller=object()), "'controller'"),
}


@pytest.mark.parametrize("make,meta,needle", BAD_WRITES.values(), ids=BAD_WRITES.keys())
def test_failed_write_leaves_nothing(tmp_path, make, meta, needle):
    with pytest.raises(LogFormatError) as err:
        write_run(tmp_path / "run.csv", make(), meta)
    assert "run." in str(err.value) and needle in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_write_into_missing_directory(tmp_path):
    with pytest.raises(LogFormatError, match="does not exist"):
        write_run(tmp_path / "nope" / "run.csv", good_columns(), META)
    assert list(tmp_path.iterdir()) == []


def test_writer_accepts_numpy_meta_and_lists(tmp_path):
    cols = {k: list(v) for k, v in good_columns().items()}
    meta = meta_with(
        sample_rate_hz=np.float64(200.0),
        locked_joints=np.array([1, 2]),
        contact={"plane_z_m": np.float32(0.5), "normal": (0, 0, 1)},
    )
    write_run(tmp_path / "run.csv", cols, meta)
    run = read_run(tmp_path / "run.csv")
    assert run.meta["locked_joints"] == [1, 2] and run.meta["sample_rate_hz"] == 200.0


def _good_pair(tmp_path) -> tuple[Path, dict[str, bytes]]:
    path = tmp_path / "run.csv"
    write_run(path, good_columns(), META)
    return path, {p.name: p.read_bytes() for p in tmp_path.iterdir()}


@pytest.mark.parametrize("fail_at", [1, 2])
def test_failure_while_moving_keeps_old_pair(tmp_path, monkeypatch, fail_at):
    path, before = _good_pair(tmp_path)
    real_replace, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == fail_at:
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    cols = good_columns()
    cols["q1"] = cols["q1"] + 1.0
    with pytest.raises(OSError, match="disk full"):
        write_run(path, cols, meta_with(experiment="free"))
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert read_run(path).meta["experiment"] == "torque_sine"


def test_failure_while_writing_keeps_old_pair(tmp_path, monkeypatch):
    path, before = _good_pair(tmp_path)

    def fsync(fd):
        raise OSError("I/O error")

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(OSError, match="I/O error"):
        write_run(path, good_columns(), meta_with(experiment="free"))
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_failure_leaves_no_new_pair(tmp_path, monkeypatch):
    real_replace, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError):
        write_run(tmp_path / "run.csv", good_columns(), META)
    assert list(tmp_path.iterdir()) == []


def test_overwrite_replaces_pair(tmp_path):
    path, _ = _good_pair(tmp_path)
    write_run(path, good_columns(3), meta_with(experiment="free"))
    run = read_run(path)
    assert run.n_samples == 3 and run.experiment == "free"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.json"]


# ------------------------------------------------------------------------ constants


def test_constants_follow_the_page():
    assert FORMAT == "pneumatic-arm-log/1"
    assert len(REQUIRED_COLUMNS) == 13 and REQUIRED_COLUMNS[0] == "t"
    assert len(OPTIONAL_COLUMNS) == 14 and not set(REQUIRED_COLUMNS) & set(OPTIONAL_COLUMNS)
    assert set(EXPERIMENTS) == {
        "valve_fill",
        "valve_exhaust",
        "torque_sine",
        "trajectory",
        "hybrid_force",
        "free",
    }
    assert logs.__doc__.splitlines()[0] == ("Reader and writer of LOG_FORMAT.md runs (pneumatic-arm-log/1).")


def test_reads_a_long_run(tmp_path):
    """40 s at 500 Hz, 20 columns (its speed is measured by benchmarks/bench_logs.py)."""
    n = 20_000
    cols = good_columns(n)
    for c in ("fx", "fy", "q_ref1", "q_ref2", "q_ref3"):
        cols[c] = np.zeros(n)
    write_run(tmp_path / "long.csv", cols, META)
    run = read_run(tmp_path / "long.csv")
    assert run.n_samples == n and len(run.columns) == 20
    np.testing.assert_array_equal(run["t"], cols["t"])


def test_gauge_supply_is_refused_naming_the_column(tmp_path):
    """Gauge pressures of a torque sine pass every range check (chambers at 2-7 bar); the supply
    column, one atmosphere below the sidecar's setting, gives them away."""
    cols = good_columns(50)
    gauge = {k: (v - 101325.0 if k.startswith(("pa", "pb", "ps")) else v) for k, v in cols.items()}
    with pytest.raises(LogFormatError, match=r"column 'ps' peaks at 689500 Pa.*gauge pressures"):
        read_run(put(tmp_path, csv_text(gauge)))
    # the same run read with the regulator really set one atmosphere lower is accepted
    assert read_run(put(tmp_path, csv_text(gauge), meta_with(supply_pressure_pa=689500.0))).meta["supply_pressure_pa"] == 689500.0


def test_a_sagging_supply_is_not_mistaken_for_gauge(tmp_path):
    """A supply that droops under flow (here to one atmosphere below its setting for a third of
    the run) still reads: at rest it is back at its setting."""
    cols = good_columns(60)
    cols["ps"] = np.where(np.arange(60) % 3 == 0, 790825.0 - 101325.0, 790825.0)
    assert read_run(put(tmp_path, csv_text(cols))).columns["ps"].min() == 689500.0
