"""Blind tests of the diagnosis: runs made with an unmodelled effect the diagnoser is not told of.

Each case draws (seeded) one effect of DIAGNOSIS.md, or none, with random joint(s) and a
magnitude within MODEL.md §7's ranges, puts it in the project's simulator (the nominal plant,
PlantSettings(valve_dynamics=False, friction=False), sensor noise on, 4 RK4 steps per tick so
that a delay or a fast filter is integrated faithfully) and records two runs: two-tone torque
references on every joint with the arm held, and the first 6 s of the E3 trajectory. The
diagnoser is then given the files only.

So that the diagnosis is not tuned to the simulator's own formulas, the plant often
implements an effect differently from both the project's effect and the diagnosis's
candidate: friction with an exponential Stribeck curve or a LuGre presliding state; a first-
or third-order valve filter; a soft (tanh) flow saturation; a regulator that also vents; a
film coefficient that grows with the piston's speed; a laminar (P^2) leak.

The always-on study has 24 single cases (each also diagnosed from its trajectory run alone) and six
bundles of two effects at once; ``DIAGNOSIS_BLIND_FULL=1`` adds a longer one (about 60
more single cases and all 28 pairs, tens of minutes).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from multiprocessing import get_context

import numpy as np
import pytest

from lab.control.hierarchy import TorqueHierarchy
from lab.control.references import FivePoseTrajectory, clip_to_limits
from lab.control.tracking import SlotineLi, SlotineLiGains
from lab.logs import write_run
from lab.params import N_JOINTS, load_params
from lab.sim import experiments as ex
from lab.sim.effects import (
    Delay,
    Effect,
    FlowSaturation,
    Friction,
    HeatTransfer,
    Leakage,
    Payload,
    SupplyPressureDrop,
    ValveDynamics,
)

PER_JOINT = {"friction", "valve_dynamics", "flow_saturation", "heat_transfer", "leakage", "delay"}


# --------------------------------------------------------------------------- the runs


def torque_all(ps: ex.PlantSettings, effects: tuple, seed: int, duration_s: float = 5.0):
    """Every joint locked and driven by the nonlinear torque loop (17) along two tones plus an
    offset: slow swings for leaks and heat, fast ones that drive the valves to +-10 mA."""
    plant = ex.make_plant(ps, ex.ALL_JOINTS, extra_effects=effects)
    params = plant.params
    q = ex.mid_stroke_q(params)
    q[0] += 0.3
    q[1] -= 0.2
    q[2] += 0.4
    p0 = 0.55 * ps.p_supply_pa
    x0 = plant.initial_state(q, [p0] * 3, [p0] * 3)
    ctrl = ex.make_torque_loop(params, ex.TorqueSineSettings())
    amp_slow, f_slow, off = (12.0, 14.0, 6.0), (1.1, 0.8, 1.4), (25.0, -25.0, 10.0)  # offsets: held ~160 kPa across each piston
    amp_fast, f_fast = (9.0, 14.0, 6.0), (4.3, 4.1, 5.3)

    def policy(m):
        tau, dtau = [0.0] * 3, [0.0] * 3
        ramp = min(1.0, m.t / 0.3)
        for j in range(3):
            ws, wf = 2 * math.pi * f_slow[j], 2 * math.pi * f_fast[j]
            tau[j] = ramp * (off[j] + amp_slow[j] * math.sin(ws * m.t) + amp_fast[j] * math.sin(wf * m.t))
            dtau[j] = ramp * (amp_slow[j] * ws * math.cos(ws * m.t) + amp_fast[j] * wf * math.cos(wf * m.t))
        return ctrl.current_ma(m, tau, dtau), tau

    res = ex.make_simulator(plant, ps, seed).run(x0, duration_s, policy, ("tau_ref1", "tau_ref2", "tau_ref3"))
    meta = ex.sidecar(
        "torque_sine",
        ps,
        plant,
        {"name": ctrl.name, "gains": ctrl.gain_dict()},
        "two-tone torque references on every joint, arm held",
    )
    return res, meta


def trajectory(ps: ex.PlantSettings, effects: tuple, seed: int, duration_s: float = 6.0):
    """E3's five-pose trajectory through Slotine-Li (33) and the torque loop (17)."""
    plant = ex.make_plant(ps, (), extra_effects=effects)
    arm, params = plant.nominal_arm, plant.params
    traj = FivePoseTrajectory()
    q0 = traj.start_rad()
    x0 = plant.initial_state(q0, *ex.balanced_pressures(plant, q0, plant.arm.gravity(q0)))
    outer = SlotineLi(arm, SlotineLiGains(8.0, (8.0, 15.0, 4.0)))
    level1 = TorqueHierarchy(ex.make_torque_loop(params, ex.TorqueSineSettings()), arm.effort_nm)
    lo, hi = arm.q_lower_rad, arm.q_upper_rad

    def policy(m):
        q_d, qd_d, qdd_d = clip_to_limits(*traj.sample(m.t), lo, hi)
        qd = level1.joint_velocity(m)
        currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, q_d, qd_d, qdd_d))
        return currents, [*q_d.tolist(), *tau]

    names = ("q_ref1", "q_ref2", "q_ref3", "tau_ref1", "tau_ref2", "tau_ref3")
    res = ex.make_simulator(plant, ps, seed).run(x0, duration_s, policy, names)
    meta = ex.sidecar("trajectory", ps, plant, {"name": "slotine_li+nonlinear_torque"}, "E3 trajectory, first 6 s")
    return res, meta


# --------------------------------------------------------------------------- variant effects


@dataclass(frozen=True)
class ExpStribeck(Effect):
    """Stribeck friction with an exponential (not Gaussian) decay:
    [tau_C + (tau_S - tau_C) exp(-|qd|/qd_s)] tanh(qd/eps) + b qd."""

    joints: tuple = (1,)
    coulomb_nm: tuple = (1.5, 1.5, 0.7)
    static_nm: tuple = (2.5, 2.5, 1.1)
    stribeck_rad_s: tuple = (0.2, 0.2, 0.5)
    viscous_nm_s: tuple = (0.2, 0.2, 0.05)
    name = "friction"

    def max_rate_per_s(self, params, m):
        return max(self.static_nm) / 0.03 / m

    def torques(self, sig, e, de):
        for jn in self.joints:
            j = jn - 1
            v = sig.qd[j]
            tc, ts = self.coulomb_nm[j], self.static_nm[j]
            sig.tau_ext[j] -= (tc + (ts - tc) * math.exp(-abs(v) / self.stribeck_rad_s[j])) * math.tanh(
                v / 0.03
            ) + self.viscous_nm_s[j] * v


@dataclass(frozen=True)
class LuGre(Effect):
    """LuGre friction (MODEL.md §7.1): bristle state z, dz/dt = qd - |qd| z / g(qd), tau = s0 z + s1 dz/dt + b qd."""

    joints: tuple = (1,)
    coulomb_nm: tuple = (1.5, 1.5, 0.7)
    static_nm: tuple = (2.2, 2.2, 1.0)
    stribeck_rad_s: tuple = (0.2, 0.2, 0.5)
    sigma0: float = 150.0
    sigma1: float = 1.0
    viscous_nm_s: tuple = (0.2, 0.2, 0.05)
    name = "friction"
    n_states = 3

    def initial_states(self, params, x):
        return [0.0] * 3

    def max_rate_per_s(self, params, m):
        return max(math.sqrt(self.sigma0 / m), self.sigma1 / m, 100.0)

    def torques(self, sig, e, de):
        for jn in self.joints:
            j = jn - 1
            v = sig.qd[j]
            g = (
                self.coulomb_nm[j] + (self.static_nm[j] - self.coulomb_nm[j]) * math.exp(-((v / self.stribeck_rad_s[j]) ** 2))
            ) / self.sigma0
            dz = v - abs(v) * e[j] / g
            de[j] = dz
            sig.tau_ext[j] -= self.sigma0 * e[j] + self.sigma1 * dz + self.viscous_nm_s[j] * v


@dataclass(frozen=True)
class FirstOrderValve(Effect):
    """A first-order spool lag with corner ``corner_hz`` (the project's spool is second order)."""

    joints: tuple = (1,)
    corner_hz: float = 30.0
    name = "valve_dynamics"
    n_states = 3
    order = 20

    def initial_states(self, params, x):
        return [0.0] * 3

    def max_rate_per_s(self, params, m):
        return 2 * math.pi * self.corner_hz

    def current(self, sig, e, de):
        w = 2 * math.pi * self.corner_hz
        for jn in self.joints:
            j = jn - 1
            de[j] = w * (sig.i_cmd[j] - e[j])
            sig.i_valve[j] = max(-10.0, min(10.0, e[j]))


@dataclass(frozen=True)
class ThirdOrderValve(Effect):
    """A second-order spool behind a first-order torque motor: third order in all."""

    joints: tuple = (1,)
    natural_hz: float = 60.0
    damping: float = 0.6
    corner_hz: float = 80.0
    name = "valve_dynamics"
    n_states = 9
    order = 20

    def initial_states(self, params, x):
        return [0.0] * 9

    def max_rate_per_s(self, params, m):
        return 2 * math.pi * max(self.natural_hz, self.corner_hz)

    def current(self, sig, e, de):
        wn = 2 * math.pi * self.natural_hz
        wc = 2 * math.pi * self.corner_hz
        for jn in self.joints:
            j = jn - 1
            a, b, c = 3 * j, 3 * j + 1, 3 * j + 2
            de[a] = wc * (sig.i_cmd[j] - e[a])
            de[b] = e[c]
            de[c] = wn * wn * (e[a] - e[b]) - 2 * self.damping * wn * e[c]
            sig.i_valve[j] = max(-10.0, min(10.0, e[b]))


@dataclass(frozen=True)
class SoftSaturation(Effect):
    """The flow saturates smoothly: i_v = i_sat tanh(i / i_sat)."""

    joints: tuple = (1,)
    i_sat_ma: float = 5.0
    name = "flow_saturation"
    order = 30

    def current(self, sig, e, de):
        for jn in self.joints:
            j = jn - 1
            sig.i_valve[j] = self.i_sat_ma * math.tanh(sig.i_valve[j] / self.i_sat_ma)


@dataclass(frozen=True)
class SpeedHeat(HeatTransfer):
    """h = h0 (1 + |piston speed| / v0): forced convection grows with the piston's speed."""

    speed_m_s: float = 0.05

    def flows(self, sig, e, de):
        air = self._params.air
        cpt = air.cp_j_per_kg_k * air.t_supply_k
        r, ts = air.r_gas_j_per_kg_k, air.t_supply_k
        for j in range(N_JOINTS):
            cyl = self._params.cylinders[j]
            boost = 1.0 + abs(cyl.pulley_radius_m * sig.qd[j]) / self.speed_m_s
            for k, (u_list, p_list, v_list) in enumerate(((sig.u_a, sig.pa, sig.va), (sig.u_b, sig.pb, sig.vb))):
                u = u_list[j]
                de[2 * j + k] = u / cpt
                if (j + 1) not in self.joints:
                    continue
                v = v_list[j]
                temp = p_list[j] * v / (e[2 * j + k] * r)
                wetted = 2.0 * cyl.area_m2 + math.pi * cyl.bore_m * v / cyl.area_m2
                out_scale = temp / ts if u < 0.0 else 1.0
                u_list[j] = u * out_scale + self.film_w_m2_k[j] * boost * wetted * (ts - temp)


@dataclass(frozen=True)
class LinearRegulator(SupplyPressureDrop):
    """A regulator that also vents: mdot = G (P_set - Ps), unclipped."""

    def flows(self, sig, e, de):
        p = self._params
        cpt = p.air.cp_j_per_kg_k * p.air.t_supply_k
        drawn = 0.0
        for j in range(N_JOINTS):
            if sig.i_valve[j] > 0.0 and sig.u_a[j] > 0.0:
                drawn += sig.u_a[j]
            elif sig.i_valve[j] < 0.0 and sig.u_b[j] > 0.0:
                drawn += sig.u_b[j]
        reg = self.conductance_kg_s_pa * ((self.p_set_pa or p.air.p_supply_pa) - e[0])
        de[0] = p.air.r_gas_j_per_kg_k * p.air.t_supply_k / self.volume_m3 * (reg - drawn / cpt)


def draw_case(kind: str, variant: int, seed: int, joints: tuple[int, ...] | None = None) -> tuple[tuple, tuple[int, ...], str]:
    """(plant effects, the joints it acts on, a description) of one case, drawn from ``seed``
    (``joints``: the joints of a joint's own effect, else drawn)."""
    if "+" in kind:
        return draw_pair(kind, variant, seed)
    rng = np.random.default_rng(seed)
    params = load_params()
    r = np.array([c.pulley_radius_m for c in params.cylinders])
    nj = rng.choice([1, 2], p=[0.6, 0.4])
    drawn = tuple(sorted(int(j) for j in rng.choice([1, 2, 3], size=nj, replace=False)))
    joints = drawn if joints is None else joints
    u = rng.uniform
    if kind == "none":
        return (), (), "no effect"
    if kind == "friction":  # MODEL.md §7.1, at the piston: F_C 40-60 N, F_S 70-100 N, v_s 5-10 mm/s, b 100-300 N s/m
        fc, fs, vs, bv = u(40, 60), u(70, 100), u(5e-3, 10e-3), u(100, 300)
        tc, ts, w, b = tuple(r * fc), tuple(r * fs), tuple(vs / r), tuple(r * r * bv)
        if variant == 0:
            eff = Friction(
                joints=joints, coulomb_nm=tc, static_nm=ts, stribeck_rad_s=w, viscous_nm_s=b, smoothing_rad_s=1e-3 / max(r)
            )
        elif variant == 1:
            eff = ExpStribeck(joints=joints, coulomb_nm=tc, static_nm=ts, stribeck_rad_s=w, viscous_nm_s=b)
        else:
            eff = LuGre(joints=joints, coulomb_nm=tc, static_nm=ts, stribeck_rad_s=w, viscous_nm_s=b)
    elif kind == "valve_dynamics":  # §4.5, §7.2: about 40 Hz
        if variant == 0:
            eff = ValveDynamics(natural_hz=u(25, 60), damping=u(0.55, 0.9), joints=joints)
        elif variant == 1:
            eff = FirstOrderValve(joints=joints, corner_hz=u(20, 45))
        else:
            eff = ThirdOrderValve(joints=joints, natural_hz=u(35, 70), damping=u(0.5, 0.8), corner_hz=u(60, 120))
    elif kind == "flow_saturation":  # §7.3: below the driver's 10 mA
        isat = u(3.5, 7.0)
        eff = FlowSaturation(joints=joints, i_sat_ma=isat) if variant == 0 else SoftSaturation(joints=joints, i_sat_ma=isat)
    elif kind == "supply_pressure_drop":  # §7.4: V_s about 1 L, G_reg about 3e-7 kg/(s Pa)
        vol, g = u(0.5e-3, 2e-3), u(2e-7, 5e-7)
        cls = SupplyPressureDrop if variant == 0 else LinearRegulator
        eff, joints = cls(volume_m3=vol, conductance_kg_s_pa=g), ()
    elif kind == "heat_transfer":  # §2.2(b): h_c 10-50 W/(m^2 K)
        h = u(10, 50)
        eff = (
            HeatTransfer(joints=joints, film_w_m2_k=h)
            if variant == 0
            else SpeedHeat(joints=joints, film_w_m2_k=h, speed_m_s=u(0.02, 0.1))
        )
    elif kind == "leakage":  # §7.6: C_LP, C_LC 2e-12 - 1e-11 kg/(s Pa)
        c = 10 ** u(np.log10(2e-12), -11)
        if variant == 0:
            eff = Leakage(joints=joints, cross_coeff=c, atm_coeff=0.0)
        elif variant == 1:
            eff = Leakage(joints=joints, cross_coeff=0.0, atm_coeff=c)
        else:  # laminar: mdot = C' (p_hi^2 - p_lo^2), about C (p_hi - p_lo) at 4 bar
            eff = Leakage(joints=joints, cross_coeff=c / 8e5, atm_coeff=c / 8e5 * u(0, 1), law="laminar")
    elif kind == "delay":  # §7.9: a few ms
        eff = Delay(joints=joints, delay_s=u(0.002, 0.006))
    elif kind == "payload":
        eff, joints = Payload(mass_kg=u(0.5, 3.0)), ()
    else:
        raise ValueError(kind)
    return (eff,), joints, repr(eff)


def draw_pair(kinds: str, variant: int, seed: int) -> tuple[tuple, dict, str]:
    """Two effects at once (``"a+b"``), each drawn as a single case; two joint's-own effects go
    on different joints (so that each joint's behaviour has one cause, and a delay is not
    hidden by a spool that reads the undelayed command). Returns (effects, {effect: joints},
    description)."""
    a, b = kinds.split("+")
    rng = np.random.default_rng(seed + 7919)
    ja, jb = (int(j) for j in rng.choice([1, 2, 3], size=2, replace=False))
    effects, truth, desc = (), {}, []
    for kind, j, s in ((a, ja, seed), (b, jb, seed + 5000)):
        eff, joints, d = draw_case(kind, variant, s, joints=(j,) if kind in PER_JOINT else None)
        effects += eff
        truth[kind] = list(joints)
        desc.append(d)
    return effects, truth, " + ".join(desc)


def make_case(case: tuple, out_dir: str) -> dict:
    """Simulate one case's runs into ``out_dir``; return what the diagnoser must not see."""
    kind, variant, seed, drop_ps = case
    effects, joints, desc = draw_case(kind, variant, seed)
    joints = joints if isinstance(joints, dict) else list(joints)
    ps = ex.PlantSettings(substeps=4)
    files = []
    for name, runner in (("torque", torque_all), ("traj", trajectory)):
        res, meta = runner(ps, effects, seed)
        cols = dict(res.columns)
        if drop_ps:
            cols.pop("ps")
        path = os.path.join(out_dir, f"{kind}_{variant}_{seed}_{name}.csv")
        write_run(path, cols, meta)
        files.append(path)
    return {"kind": kind, "variant": variant, "seed": seed, "joints": joints, "desc": desc, "files": files}


def _diagnose(files: list[str]) -> dict:
    from lab.diagnosis import diagnose

    return diagnose(files)


#: (effect, variant, seed, drop the ps column) of the always-on study
CASES = [
    ("none", 0, 1, False),
    ("none", 0, 2, False),
    ("none", 0, 3, False),
    ("none", 0, 4, True),
    ("none", 0, 5, False),
    ("friction", 0, 11, False),
    ("friction", 1, 12, False),
    ("friction", 2, 13, False),
    ("valve_dynamics", 0, 21, False),
    ("valve_dynamics", 1, 22, False),
    ("valve_dynamics", 2, 23, False),
    ("flow_saturation", 0, 31, False),
    ("flow_saturation", 1, 32, False),
    ("supply_pressure_drop", 0, 41, False),
    ("supply_pressure_drop", 1, 42, False),
    ("heat_transfer", 0, 51, False),
    ("heat_transfer", 1, 52, False),
    ("leakage", 0, 61, False),
    ("leakage", 1, 62, False),
    ("leakage", 2, 63, True),
    ("delay", 0, 71, False),
    ("delay", 0, 72, False),
    ("payload", 0, 81, False),
    ("payload", 0, 82, True),
]
OPERATING_MISSES_ALLOWED = 0  #: trajectory-alone cases neither right nor rightly "not exercised"
#: two withheld effects at once (forward selection), always on: (pair, variant, seed, drop ps)
PAIR_CASES = [
    ("friction+leakage", 0, 301, False),
    ("valve_dynamics+payload", 0, 302, False),
    ("heat_transfer+delay", 0, 303, False),
    ("flow_saturation+friction", 0, 304, False),
    ("supply_pressure_drop+payload", 0, 305, False),
    ("leakage+valve_dynamics", 1, 306, False),
]
_KINDS = ("friction", "valve_dynamics", "flow_saturation", "supply_pressure_drop", "heat_transfer", "leakage", "delay", "payload")
#: every pair of the library's effects (the long study)
FULL_PAIRS = [
    (f"{a}+{b}", k % 2, 400 + k, k % 5 == 2)
    for k, (a, b) in enumerate((a, b) for i, a in enumerate(_KINDS) for b in _KINDS[i + 1 :])
]
VARIANTS = {"none": 1, "friction": 3, "valve_dynamics": 3, "flow_saturation": 2, "supply_pressure_drop": 2, "heat_transfer": 2}
VARIANTS |= {"leakage": 3, "delay": 1, "payload": 1}
FULL_CASES = [(kind, (seed // 9) % n, 1000 + seed, seed % 7 == 3) for seed, (kind, n) in enumerate(list(VARIANTS.items()) * 7)]


def run_study(cases: list[tuple], out_dir: str, operating: bool = False) -> list[dict]:
    """Make every case's runs, then diagnose each from its files alone (two processes); with
    ``operating``, also each from its trajectory run alone (``operating`` in the results)."""
    with get_context("fork").Pool(2) as pool:
        made = pool.starmap(make_case, [(c, out_dir) for c in cases])
        docs = pool.map(_diagnose, [m["files"] for m in made] + ([[m["files"][1]] for m in made] if operating else []))
    out = []
    for k, (m, doc) in enumerate(zip(made, docs)):
        if "+" in m["kind"]:
            v = doc["verdict"]
            out.append(
                {
                    **m,
                    "verdict": v,
                    "chosen": {e["effect"]: e["joints"] for e in v["effects"]},
                    "exact_set": {e["effect"] for e in v["effects"]} == set(m["joints"]),
                    "shrink": v["shrink"],
                }
            )
            continue
        if operating:
            ov = docs[len(made) + k]["verdict"]
            missing = {e["effect"] for e in ov["not_exercised"]}
            small = {e["effect"] for e in ov.get("too_small", [])}  # found, too small to matter
            m = {
                **m,
                "operating": {
                    "verdict": ov["effect"],
                    "effects": [e["effect"] for e in ov["effects"]],
                    "not_exercised": sorted(missing),
                    "too_small": sorted(small),
                    "right": ov["effect"] == m["kind"] or (ov["effect"] == "none" and m["kind"] in missing | small),
                },
            }
        by_effect = {c["effect"]: c for c in doc["candidates"]}
        v = doc["verdict"]
        right = v["effect"] == m["kind"] and (m["kind"] not in PER_JOINT or v["joints"] == m["joints"])
        true = by_effect.get(m["kind"])
        out.append(
            {
                **m,
                "verdict": v,
                "right": right,
                "true_shrink": None if true is None else true["shrink"],
                "gap": doc["gap"]["total"],
                "extra_effects": [e["effect"] for e in v["effects"][1:]],
                "top": [(c["effect"], round(c["shrink"], 3), c["joints"], c["significant"]) for c in doc["candidates"][:3]],
            }
        )
    return out


def pair_scores(results: list[dict]) -> dict:
    pairs = [r for r in results if "+" in r["kind"]]
    return {
        "bundles": len(pairs),
        "exact_sets": sum(r["exact_set"] for r in pairs),
        "median_shrink": float(np.median([r["shrink"] for r in pairs])) if pairs else None,
        "misses": [(r["kind"], r["seed"], sorted(r["chosen"])) for r in pairs if not r["exact_set"]],
    }


def operating_scores(results: list[dict]) -> dict:
    runs = [r for r in results if "operating" in r]
    return {
        "cases": len(runs),
        "right": sum(r["operating"]["right"] for r in runs),
        "misses": [
            (r["kind"], r["seed"], r["operating"]["verdict"], r["operating"]["not_exercised"])
            for r in runs
            if not r["operating"]["right"]
        ],
    }


def scores(results: list[dict]) -> dict:
    results = [r for r in results if "+" not in r["kind"]]
    if not results:
        return {"cases": 0}
    effect = [r for r in results if r["kind"] != "none"]
    clean = [r for r in results if r["kind"] == "none"]
    joint_cases = [r for r in effect if r["kind"] in PER_JOINT and r["verdict"]["effect"] == r["kind"]]
    # "well beyond noise": a nominal gap three times what clean runs show (at least 0.002)
    beyond = 3.0 * max([r["gap"] for r in clean] + [0.002])
    return {
        "cases": len(results),
        "accuracy": sum(r["right"] for r in results) / len(results),
        "joints_right": sum(r["verdict"]["joints"] == r["joints"] for r in joint_cases) / max(1, len(joint_cases)),
        "true_shrink_at_least_half": sum((r["true_shrink"] or 0.0) >= 0.5 for r in effect) / max(1, len(effect)),
        "min_true_shrink": min((r["true_shrink"] or 0.0) for r in effect) if effect else None,
        "none_on_effect": sum(r["verdict"]["effect"] == "none" for r in effect),
        "none_on_effect_beyond_noise": sum(r["verdict"]["effect"] == "none" and r["gap"] > beyond for r in effect),
        "beyond_noise_gap": beyond,
        "false_positives_on_clean": sum(r["verdict"]["effect"] != "none" for r in clean),
        "cases_with_extra_effects": sum(bool(r["extra_effects"]) for r in effect),
        "clean_cases": len(clean),
    }


def _report(results: list[dict], path: str) -> dict:
    s = scores(results)
    with open(path, "w") as f:
        json.dump({"scores": s, "cases": results}, f, indent=1, default=str)
    for r in results:
        v = r["verdict"]
        case = f"{r['kind']}/{r['variant']} seed {r['seed']} joints {r['joints']}"
        if "+" in r["kind"]:
            print(f"{'ok ' if r['exact_set'] else 'BAD'} {case} -> {r['chosen']} shrink {v['shrink']:.2f}")
            continue
        mark = "ok " if r["right"] else "BAD"
        extra = f" (+ {', '.join(r['extra_effects'])})" if r["extra_effects"] else ""
        op = r.get("operating")
        tail = f"; trajectory alone: {op['verdict']} {'ok' if op['right'] else 'BAD'}" if op else ""
        print(f"{mark} {case} -> {v['effect']} {v['joints']}{extra} shrink {v['shrink']:.2f}{tail}")
    print("scores:", s)
    print("pairs:", pair_scores(results))
    print("operating data only:", operating_scores(results))
    return s


def _check(s: dict) -> None:
    assert s["cases"] >= 20
    assert s["accuracy"] >= 0.9, s
    assert s["joints_right"] >= 0.9, s
    assert s["true_shrink_at_least_half"] >= 0.9, s
    assert s["none_on_effect_beyond_noise"] == 0, s
    assert s["false_positives_on_clean"] <= s["clean_cases"] // 10, s


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> list[dict]:
    out = tmp_path_factory.mktemp("blind")
    results = run_study(CASES + PAIR_CASES, str(out), operating=True)
    _report(results, str(out / "scores.json"))
    return results


def test_the_study_covers_every_effect(study):
    kinds = {r["kind"] for r in study if "+" not in r["kind"]}
    assert kinds == {
        "none",
        "friction",
        "valve_dynamics",
        "flow_saturation",
        "supply_pressure_drop",
        "heat_transfer",
        "leakage",
        "delay",
        "payload",
    }
    assert len(study) >= 20


def test_blind_scores(study):
    _check(scores(study))


def test_two_effects_at_once(study):
    """Forward selection: the set in verdict.effects is the true set in >= 5 of 6 bundles,
    the combined shrink's median >= 0.85 (issue 11's targets)."""
    p = pair_scores(study)
    assert p["bundles"] == 6
    assert p["exact_sets"] >= 5, p
    assert p["median_shrink"] >= 0.85, p


def test_operating_data_only(study):
    """From the trajectory run alone: the right effect, or none with the true effect in
    not_exercised or found but too small to matter (too_small); none (and nothing in
    verdict.effects) on clean runs."""
    o = operating_scores(study)
    assert o["cases"] == len(CASES)
    assert o["right"] >= o["cases"] - OPERATING_MISSES_ALLOWED, o


def test_no_run_names_its_effect(study):
    """The diagnoser sees measurements only: no sidecar or column names the effect."""
    for r in study[:6]:
        for path in r["files"]:
            side = open(path[:-4] + ".json").read()
            assert r["kind"] not in side or r["kind"] == "none"
            header = open(path).readline()
            assert "qd" not in header.split(",")  # no true states


@pytest.mark.skipif(not os.environ.get("DIAGNOSIS_BLIND_FULL"), reason="long blind study: set DIAGNOSIS_BLIND_FULL=1")
def test_blind_scores_full(tmp_path):
    results = run_study(FULL_CASES + FULL_PAIRS, str(tmp_path), operating=True)
    _check(_report(results, str(tmp_path / "scores.json")))
    p = pair_scores(results)
    assert p["exact_sets"] >= 0.75 * p["bundles"] and p["median_shrink"] >= 0.85, p
