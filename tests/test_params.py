"""robot_description/pneumatic_3r.toml carries ROBOT_SPEC.md's numbers exactly; bad files are named."""

import math
from pathlib import Path

import pytest

from lab.errors import ParameterError
from lab.params import DEFAULT_PARAMS_FILE, load_params

# ROBOT_SPEC.md, written out by hand.
SPEC_CYL = {
    "bore_m": (0.0762, 0.0762, 0.0762),
    "pulley_radius_m": (0.0322, 0.0322, 0.0142),
    "stroke_m": (0.1524, 0.1016, 0.0762),
    "q_a_end_rad": (-2.3666, -0.7924, -2.6831),
    "dead_volume_a_m3": (2.5e-5, 2.5e-5, 2.5e-5),
    "dead_volume_b_m3": (2.5e-5, 2.5e-5, 2.5e-5),
}
SPEC_Q_B_END = (2.3663, 2.3629, 2.6831)
SPEC_AREA_M2 = 4.5604e-3


def test_cylinders_match_robot_spec():
    p = load_params()
    for field, values in SPEC_CYL.items():
        assert tuple(getattr(c, field) for c in p.cylinders) == values, field
    for c, q_b in zip(p.cylinders, SPEC_Q_B_END):
        assert c.area_m2 == pytest.approx(SPEC_AREA_M2, rel=1e-4)
        assert c.q_b_end_rad == pytest.approx(q_b, abs=1e-4)


def test_air_matches_robot_spec():
    a = load_params().air
    assert (a.k, a.r_gas_j_per_kg_k, a.cp_j_per_kg_k, a.t_supply_k, a.p_atm_pa, a.p_supply_pa) == (
        1.4,
        287.0,
        1005.0,
        293.15,
        101325.0,
        790825.0,
    )


def test_valves_match_robot_spec():
    p = load_params()
    ps0, patm = 790825.0, 101325.0
    x_a = patm / ps0
    n_f = (1 - x_a) * (1 + 1.25 * x_a)
    assert n_f == pytest.approx(1.01151, abs=1e-5)  # ROBOT_SPEC's N_f
    for v in p.valves:
        assert (v.gamma, v.i_max_ma, v.dac_bits) == (0.15, 10.0, 12)
        assert v.dac_step_ma == pytest.approx(20.0 / 4095) and v.dac_max_code == 2047
        for pres in (patm, 3e5, 5.5e5, ps0):
            # fill (15): H (ps - p)(1 + bf p/ps)/(ps0 Nf); exhaust (16): H z (1 + be (1 - z))
            fill = (ps0 - pres) * (1 + 1.25 * pres / ps0) / (ps0 * n_f)
            z = (pres - patm) / (ps0 - patm)
            exh = z * (1 + 0.40 * (1 - z))
            for poly, h_w, form in (
                (v.fill_a_w, 1650.0, fill),
                (v.exhaust_a_w, 1650.0, exh),
                (v.fill_b_w, 1570.0, fill),
                (v.exhaust_b_w, 1570.0, exh),
            ):
                got = poly[0] + poly[1] * pres + poly[2] * pres**2
                assert got == pytest.approx(h_w * form, rel=1e-12, abs=1e-9)
    assert (p.spool.natural_hz, p.spool.damping) == (40.0, 0.707)


def test_sensors_match_robot_spec():
    s = load_params().sensors
    assert (s.encoder_counts_per_rev, s.pressure_noise_pa, s.force_noise_n, s.sample_rate_hz) == (432000, 300.0, 0.5, 500.0)
    assert s.encoder_step_rad == pytest.approx(2 * math.pi / 432000)


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_PARAMS_FILE.read_text()
    assert old in text
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("k = 1.4 ", "k = 'x' ", ["[air] k", "finite number"]),
        ("stroke_m = [0.1524, 0.1016, 0.0762]", "stroke_m = [0.1524, 0.1016]", ["[actuators] stroke_m", "3 numbers"]),
        ("bore_m = [0.0762, 0.0762, 0.0762]", "bore_m = [0.0762, -0.0762, 0.0762]", ["joint 2", "non-positive"]),
        ("[sensors]", "[sensorz]", ["missing table [sensors]"]),
        ("gamma = 0.15", "gamma = = 0.15", ["p.toml"]),
    ],
)
def test_bad_parameter_file_names_file_and_key(tmp_path, old, new, words):
    path = _edited(tmp_path, old, new)
    with pytest.raises(ParameterError) as e:
        load_params(path)
    msg = str(e.value)
    assert str(path) in msg
    for w in words:
        assert w in msg


def test_missing_parameter_file(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "none.toml")
