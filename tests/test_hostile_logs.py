"""Hostile and broken files against the log reader and writer (issue 13, items 8 and 10).

A property-based fuzz (hypothesis, a bounded number of examples): random byte edits of a valid
run either read back equal or raise :class:`LogFormatError`, never anything else.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from lab.errors import LogFormatError
from lab.logs import CSV_HASH_KEY, STALE_TEMP_S, read_run, write_run

REPO = Path(__file__).resolve().parents[1]
VALIDATE_LOG = REPO.parent / "shared" / "tools" / "validate_log.py"
META = {"robot": "pneumatic_3r", "experiment": "torque_sine", "sample_rate_hz": 500.0, "description": "fuzz"}


def columns(n: int = 8, offset: float = 0.0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    cols = {"t": np.arange(n) / 500.0}
    for name, centre in (("q", 0.0), ("pa", 3e5), ("pb", 4e5), ("i", 0.0)):
        for j in (1, 2, 3):
            cols[f"{name}{j}"] = centre + (1e4 if name[0] == "p" else 1.0) * rng.uniform(-1, 1, n) + offset
    cols["ps"] = np.full(n, 790825.0)
    return cols


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lab", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


# --- item 8: a sidecar nested 5000 deep -------------------------------------------------------------


def test_a_deeply_nested_sidecar_is_a_one_line_error(tmp_path):
    path = tmp_path / "deep.csv"
    write_run(path, columns(), META)
    side = json.loads(path.with_suffix(".json").read_text())
    side.pop(CSV_HASH_KEY, None)
    text = json.dumps(side)[:-1] + ', "controller": ' + "[" * 5000 + "]" * 5000 + "}"
    path.with_suffix(".json").write_text(text)
    with pytest.raises(LogFormatError, match="nested too deeply"):
        read_run(path)
    out = cli("diagnose", str(path), "--out", str(tmp_path / "out"), cwd=REPO)
    assert out.returncode == 2, out.stderr[-2000:]
    errors = [line for line in out.stderr.splitlines() if not line.startswith("[")]  # not the progress lines
    assert "Traceback" not in out.stderr and len(errors) == 1 and "deep.json" in errors[0], out.stderr[-2000:]


def test_a_deeply_nested_meta_is_refused_by_the_writer(tmp_path):
    deep: list = []
    for _ in range(5000):
        deep = [deep]
    with pytest.raises(LogFormatError, match="nested too deeply"):
        write_run(tmp_path / "w.csv", columns(), {**META, "controller": deep})
    assert list(tmp_path.iterdir()) == []


# --- item 10: the pair is one step ----------------------------------------------------------------


KILL_AFTER_FIRST_MOVE = """
import os, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_hostile_logs import META, columns
from lab.logs import write_run
real = os.replace
def replace(src, dst):
    real(src, dst)
    os._exit(9)  # killed between the two moves: no clean-up runs
os.replace = replace
write_run({path!r}, columns(8, offset=0.5), {{**META, "experiment": "free"}})
"""


def test_a_kill_between_the_moves_never_reads_as_a_pair(tmp_path):
    path = tmp_path / "run.csv"
    write_run(path, columns(), META)
    old = read_run(path)
    script = KILL_AFTER_FIRST_MOVE.format(tests=str(REPO / "tests"), path=str(path))
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 9, out.stderr
    with pytest.raises(LogFormatError, match=CSV_HASH_KEY):
        read_run(path)  # a new file beside an old one: refused, not read as a valid pair
    assert old.experiment == "torque_sine"


def test_the_pair_passes_the_reference_checker_and_records_the_csv_hash(tmp_path):
    path = tmp_path / "run.csv"
    write_run(path, columns(), META)
    side = json.loads(path.with_suffix(".json").read_text())
    assert len(side[CSV_HASH_KEY]) == 64 and CSV_HASH_KEY not in read_run(path).meta
    if VALIDATE_LOG.exists():
        out = subprocess.run([sys.executable, str(VALIDATE_LOG), str(path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr
    # a sidecar without the key (anyone else's runs) is read as before
    side.pop(CSV_HASH_KEY)
    path.with_suffix(".json").write_text(json.dumps(side))
    assert read_run(path).experiment == "torque_sine"


def test_stale_temporaries_of_killed_writes_are_swept(tmp_path):
    path = tmp_path / "run.csv"
    stale = [tmp_path / ".run.csv.0123456789ab.tmp", tmp_path / ".run.json.ba9876543210.bak"]
    fresh = tmp_path / ".run.csv.aaaaaaaaaaaa.tmp"  # maybe another writer's, under way: kept
    other = tmp_path / ".other.csv.0123456789ab.tmp"
    for p in [*stale, fresh, other]:
        p.write_text("x")
    old = time.time() - 2 * STALE_TEMP_S
    for p in [*stale, other]:
        os.utime(p, (old, old))
    write_run(path, columns(), META)
    assert not any(p.exists() for p in stale)
    assert fresh.exists() and other.exists()


# --- the fuzz ------------------------------------------------------------------------------------------

_ORIGINAL: dict[str, bytes] = {}


def _original(tmp_path_factory) -> dict[str, bytes]:
    if not _ORIGINAL:
        d = tmp_path_factory.mktemp("fuzz-original")
        write_run(d / "run.csv", columns(), META)
        _ORIGINAL.update({p.suffix: p.read_bytes() for p in d.iterdir()})
    return _ORIGINAL


EDIT = st.tuples(
    st.sampled_from([".csv", ".json"]),
    st.sampled_from(["replace", "insert", "delete"]),
    st.floats(0.0, 1.0, exclude_max=True),
    st.binary(min_size=1, max_size=4)
    | st.sampled_from([b",", b"\n", b"\r", b"nan", b"-", b"e9", b"\xff", b"{", b"]", b'"', b"\\u0000", b"1e999"]),
)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(EDIT, min_size=1, max_size=3))
@example(edits=[(".csv", "replace", 0.5, b"\x00"), (".csv", "delete", 0.5, b"\x00"), (".json", "replace", 0.6875, b" ")])
def test_random_byte_edits_read_back_equal_or_raise_the_one_typed_error(tmp_path_factory, tmp_path, edits):
    original = _original(tmp_path_factory)
    expected = read_run_bytes(tmp_path / "ref", original)
    files = dict(original)
    for which, how, where, data in edits:
        b = bytearray(files[which])
        k = int(where * len(b))
        if how == "replace":
            b[k : k + len(data)] = data
        elif how == "insert":
            b[k:k] = data
        else:
            del b[k : k + len(data)]
        files[which] = bytes(b)
    try:
        run = read_run_bytes(tmp_path / "edited", files)
    except LogFormatError as e:
        assert "\n" not in str(e)
        return
    if CSV_HASH_KEY not in json.loads(files[".json"]):  # an edit took the hash's key: anyone else's sidecar,
        assert run.columns.keys() == expected.columns.keys()  # read as before, whatever valid CSV it is beside
        return
    assert files[".csv"] == original[".csv"]  # the sidecar's hash admits no other CSV
    assert run.columns.keys() == expected.columns.keys()
    for name, values in expected.columns.items():
        np.testing.assert_array_equal(run.columns[name], values)


def read_run_bytes(folder: Path, files: dict[str, bytes]):
    folder.mkdir(exist_ok=True)
    for suffix, data in files.items():
        (folder / f"run{suffix}").write_bytes(data)
    return read_run(folder / "run.csv")
