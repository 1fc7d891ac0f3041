"""Frozen parameter dataclasses of the arm, loaded from ``robot_description/pneumatic_3r.toml``.

SI units throughout, absolute pressures. The rigid bodies live in the URDF (``lab.model.arm``);
this module holds the air, the cylinders, the servovalves and the sensors (ROBOT_SPEC.md).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from pathlib import Path

from lab import ROBOT_DESCRIPTION_DIR
from lab.errors import ParameterError

DEFAULT_PARAMS_FILE = ROBOT_DESCRIPTION_DIR / "pneumatic_3r.toml"
N_JOINTS = 3


@dataclass(frozen=True)
class AirParams:
    """Air and supply (ROBOT_SPEC.md "Air and supply")."""

    k: float  #: cp/cv [-]
    r_gas_j_per_kg_k: float  #: specific gas constant R [J/(kg K)]
    cp_j_per_kg_k: float  #: [J/(kg K)]
    t_supply_k: float  #: supply temperature T_s [K]
    p_atm_pa: float  #: exhaust (atmospheric) pressure [Pa]
    p_supply_pa: float  #: nominal regulated supply P_s0 [Pa]

    @property
    def cv_j_per_kg_k(self) -> float:
        return self.cp_j_per_kg_k / self.k


@dataclass(frozen=True)
class CylinderParams:
    """One joint's double-acting cable cylinder, Eqs. (2)-(3) and (8)."""

    bore_m: float
    pulley_radius_m: float  #: r [m]
    stroke_m: float  #: L [m]
    q_a_end_rad: float  #: joint angle with the piston at the A end (theta = 0) [rad]
    dead_volume_a_m3: float  #: V_a0 [m^3]
    dead_volume_b_m3: float  #: V_b0 [m^3]

    @cached_property
    def area_m2(self) -> float:
        """Piston area A = pi bore^2 / 4, both faces [m^2]."""
        return math.pi * self.bore_m**2 / 4.0

    @cached_property
    def theta_max_rad(self) -> float:
        """Full-stroke pulley angle L / r [rad]."""
        return self.stroke_m / self.pulley_radius_m

    @property
    def q_b_end_rad(self) -> float:
        return self.q_a_end_rad + self.theta_max_rad


Poly = tuple[float, float, float]


@dataclass(frozen=True)
class ValveParams:
    """One joint's servovalve: the flow surfaces (15)-(16) as ``poly_w`` polynomials.

    Each path's enthalpy flow is ``u = h(s) * (c0 + c1 p + c2 p^2)`` [W] at the nominal supply
    ``p_supply_nominal_pa`` (the ``poly_w`` of DIAGNOSIS.md's valve.json), with
    ``h(s) = (1+gamma) s - gamma s^2`` and ``s = |i| / i_max``. Fill paths scale homogeneously
    with the supply pressure (MODEL.md §4.3): ``u(p, ps) = ps/ps0 * poly(p * ps0/ps)``.
    """

    fill_a_w: Poly
    exhaust_a_w: Poly
    fill_b_w: Poly
    exhaust_b_w: Poly
    gamma: float
    i_max_ma: float
    p_supply_nominal_pa: float
    p_atm_pa: float
    dac_bits: int = 12

    @cached_property
    def dac_step_ma(self) -> float:
        """One D/A code: 20 mA / 4095 for 12 bits (mid-tread, codes -2047..+2047)."""
        return 2.0 * self.i_max_ma / (2**self.dac_bits - 1)

    @cached_property
    def dac_max_code(self) -> int:
        return 2 ** (self.dac_bits - 1) - 1

    @classmethod
    def from_datasheet(
        cls,
        h_fill_a_w: float,
        h_exhaust_a_w: float,
        h_fill_b_w: float,
        h_exhaust_b_w: float,
        beta_fill: float,
        beta_exhaust: float,
        gamma: float,
        i_max_ma: float,
        dac_bits: int,
        air: AirParams,
    ) -> ValveParams:
        """Build the polynomials from ROBOT_SPEC.md's H, beta form of (15)-(16)."""
        ps0, patm = air.p_supply_pa, air.p_atm_pa
        x_a = patm / ps0
        n_f = (1.0 - x_a) * (1.0 + beta_fill * x_a)
        # (15): (ps0 - p)(1 + bf p/ps0)/(ps0 Nf)
        fill = (1.0 / n_f, (beta_fill - 1.0) / (ps0 * n_f), -beta_fill / (ps0**2 * n_f))
        # (16): z (1 + be (1 - z)), z = (p - patm)/(ps0 - patm)
        span = ps0 - patm
        a0, a1 = -patm / span, 1.0 / span  # z = a0 + a1 p
        be = beta_exhaust
        exh = (
            a0 * (1.0 + be) - be * a0**2,
            a1 * (1.0 + be) - 2.0 * be * a0 * a1,
            -be * a1**2,
        )

        def scaled(c: Poly, h_w: float) -> Poly:
            return (c[0] * h_w, c[1] * h_w, c[2] * h_w)

        return cls(
            fill_a_w=scaled(fill, h_fill_a_w),
            exhaust_a_w=scaled(exh, h_exhaust_a_w),
            fill_b_w=scaled(fill, h_fill_b_w),
            exhaust_b_w=scaled(exh, h_exhaust_b_w),
            gamma=gamma,
            i_max_ma=i_max_ma,
            p_supply_nominal_pa=ps0,
            p_atm_pa=patm,
            dac_bits=dac_bits,
        )


@dataclass(frozen=True)
class SpoolParams:
    """Second-order servovalve spool dynamics (MODEL.md §4.5), plant only."""

    natural_hz: float
    damping: float


@dataclass(frozen=True)
class SensorParams:
    """Sensors as logged (ROBOT_SPEC.md "Sensors")."""

    encoder_counts_per_rev: int
    pressure_noise_pa: float  #: white noise standard deviation [Pa]
    force_noise_n: float  #: tip F/T sensor noise standard deviation [N]
    sample_rate_hz: float

    @property
    def encoder_step_rad(self) -> float:
        return 2.0 * math.pi / self.encoder_counts_per_rev


@dataclass(frozen=True)
class RobotParams:
    """Everything of the arm that is not in the URDF."""

    air: AirParams
    cylinders: tuple[CylinderParams, CylinderParams, CylinderParams]
    valves: tuple[ValveParams, ValveParams, ValveParams]
    spool: SpoolParams
    sensors: SensorParams
    source: Path

    def with_supply(self, p_supply_pa: float) -> RobotParams:
        """The same arm with another regulated supply pressure (the valves keep their fit)."""
        return replace(self, air=replace(self.air, p_supply_pa=p_supply_pa))


def _table(doc: dict, name: str, path: Path) -> dict:
    if not isinstance(doc.get(name), dict):
        raise ParameterError(f"{path}: missing table [{name}]")
    return doc[name]


def _number(tab: dict, key: str, section: str, path: Path) -> float:
    v = tab.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{path}: [{section}] {key} must be a finite number, got {v!r}")
    return float(v)


def _per_joint(tab: dict, key: str, section: str, path: Path) -> list[float]:
    v = tab.get(key)
    if not isinstance(v, list) or len(v) != N_JOINTS:
        raise ParameterError(f"{path}: [{section}] {key} must be a list of {N_JOINTS} numbers, got {v!r}")
    return [_number({key: x}, key, section, path) for x in v]


@lru_cache(maxsize=8)
def load_params(path: Path = DEFAULT_PARAMS_FILE) -> RobotParams:
    """Read the actuator, valve, air and sensor parameters; errors name the file and key."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{path}: parameter file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"{path}: {e}") from None
    a, c, v, s = (_table(doc, n, path) for n in ("air", "actuators", "valves", "sensors"))
    air = AirParams(**{k: _number(a, k, "air", path) for k in AirParams.__dataclass_fields__})
    cols = {k: _per_joint(c, k, "actuators", path) for k in CylinderParams.__dataclass_fields__}
    cylinders = tuple(CylinderParams(**{k: cols[k][j] for k in cols}) for j in range(N_JOINTS))
    for j, cyl in enumerate(cylinders, start=1):
        if min(cyl.bore_m, cyl.pulley_radius_m, cyl.stroke_m, cyl.dead_volume_a_m3, cyl.dead_volume_b_m3) <= 0:
            raise ParameterError(f"{path}: [actuators] joint {j} has a non-positive size")
    num = {k: _number(v, k, "valves", path) for k in v if k not in ("dac_bits",)}
    valve = ValveParams.from_datasheet(
        **{k: num[k] for k in ("h_fill_a_w", "h_exhaust_a_w", "h_fill_b_w", "h_exhaust_b_w")},
        beta_fill=num["beta_fill"],
        beta_exhaust=num["beta_exhaust"],
        gamma=num["gamma"],
        i_max_ma=num["i_max_ma"],
        dac_bits=int(_number(v, "dac_bits", "valves", path)),
        air=air,
    )
    spool = SpoolParams(_number(v, "spool_natural_hz", "valves", path), _number(v, "spool_damping", "valves", path))
    sensors = SensorParams(
        encoder_counts_per_rev=int(_number(s, "encoder_counts_per_rev", "sensors", path)),
        pressure_noise_pa=_number(s, "pressure_noise_pa", "sensors", path),
        force_noise_n=_number(s, "force_noise_n", "sensors", path),
        sample_rate_hz=_number(s, "sample_rate_hz", "sensors", path),
    )
    return RobotParams(air, cylinders, (valve, valve, valve), spool, sensors, path)  # type: ignore[arg-type]
