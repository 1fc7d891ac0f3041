"""What a student sets in a dashboard session: :class:`Settings`, their ranges and the presets.

No viser and no simulation here: the engine builds its plants from a :class:`Settings`, the page
draws its controls from :data:`RANGES`, and :func:`checked` is the one gate every change from the
page goes through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

MODES = ("torque_sine", "trajectory", "hybrid_force", "hold")
OUTER = ("slotine_li", "computed_torque")


@dataclass(frozen=True)
class Settings:
    """Everything a student sets; ranges are enforced by :data:`RANGES`."""

    mode: str = "torque_sine"
    outer: str = "slotine_li"
    joint: int = 1
    frequency_hz: float = 1.0
    amplitude_nm: float = 10.0
    k_tau_per_s: float = 40.0
    kp_ma_per_nm: float = 1.0
    omega_rad_s: float = 15.0
    lambda_per_s: float = 8.0
    p_supply_pa: float = 790825.0
    force_n: float = 50.0
    valve_dynamics: bool = True
    driver_limit_ma: float = 10.0  #: the valve driver's saturation: the valve sees at most ±this current [mA]
    friction: bool = True
    speed: float = 1.0
    seed: int = 0
    mystery_seed: int = -1  #: >= 0: the plants carry a hidden effect drawn from this seed


#: (min, max) of every numeric setting: the page's sliders use them and the server re-checks.
RANGES = {
    "joint": (1, 3),
    "frequency_hz": (0.1, 10.0),
    "amplitude_nm": (0.0, 40.0),
    "k_tau_per_s": (0.0, 400.0),
    "kp_ma_per_nm": (0.0, 5.0),
    "omega_rad_s": (1.0, 40.0),
    "lambda_per_s": (0.5, 30.0),
    "p_supply_pa": (3.0e5, 7.90825e5),
    "driver_limit_ma": (2.0, 10.0),
    "force_n": (0.0, 240.0),
    "speed": (0.1, 2.0),
    "seed": (0, 2**31 - 1),
    "mystery_seed": (-1, 2**31 - 1),
}
INTEGER_SETTINGS = ("joint", "seed", "mystery_seed")
SWITCHES = ("valve_dynamics", "friction")
SHOWN_CHARS = 40  #: a refused value is quoted up to this many characters
#: Settings that rebuild the plants when they change (the rest apply live).
REBUILD = ("mode", "outer", "joint", "p_supply_pa", "valve_dynamics", "driver_limit_ma", "friction", "seed", "mystery_seed")


def shown(value) -> str:
    """``repr(value)`` cut to :data:`SHOWN_CHARS` characters (a page can send megabytes)."""
    if isinstance(value, (str, bytes)) and len(value) > SHOWN_CHARS:
        return repr(value[:SHOWN_CHARS]) + "..."
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS + 2 else text[:SHOWN_CHARS] + "..."


def checked(s: Settings, **changes) -> Settings:
    """``s`` with ``changes``, each type- and range-checked; raises ValueError naming the field
    and quoting the value at most :data:`SHOWN_CHARS` characters long."""
    for key, value in changes.items():
        if key not in Settings.__dataclass_fields__:
            raise ValueError(f"unknown setting {shown(key)}")
        if key in RANGES:
            lo, hi = RANGES[key]
            if not (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and (isinstance(value, int) or math.isfinite(value))
                and lo <= value <= hi
            ):
                raise ValueError(f"{key} = {shown(value)} outside {lo}..{hi}")
            if key in INTEGER_SETTINGS and not isinstance(value, int):
                raise ValueError(f"{key} = {shown(value)}: a whole number")
        elif key == "mode" and value not in MODES:
            raise ValueError(f"mode = {shown(value)}: one of {', '.join(MODES)}")
        elif key == "outer" and value not in OUTER:
            raise ValueError(f"outer = {shown(value)}: one of {', '.join(OUTER)}")
        elif key in SWITCHES and not isinstance(value, bool):
            raise ValueError(f"{key} = {shown(value)}: true or false")
    return replace(s, **changes)


#: How the page names the experiments and the outer loops (the settings keep the identifiers).
MODE_LABELS = {
    "torque_sine": "Torque sine (arm held)",
    "trajectory": "Five-pose trajectory",
    "hybrid_force": "Hybrid force circle",
    "hold": "Free hold",
}
OUTER_LABELS = {"slotine_li": "Slotine-Li (33)", "computed_torque": "Computed torque (28)"}
LABELS = {"mode": MODE_LABELS, "outer": OUTER_LABELS}
#: How a step's settings read on the page.
SETTING_WORDS = {
    "mode": "experiment",
    "outer": "outer loop",
    "joint": "sine joint",
    "frequency_hz": "frequency [Hz]",
    "amplitude_nm": "amplitude [N·m]",
    "k_tau_per_s": "K [1/s]",
    "kp_ma_per_nm": "K_P [mA/N·m]",
    "omega_rad_s": "ω [rad/s]",
    "lambda_per_s": "Λ [1/s]",
    "p_supply_pa": "supply [kPa abs]",
    "force_n": "normal force [N]",
    "valve_dynamics": "valve dynamics",
    "driver_limit_ma": "driver limit [mA]",
    "friction": "seal friction",
    "speed": "speed [× real time]",
    "seed": "sensor noise seed",
    "mystery_seed": "mystery plant seed (-1: none)",
}


def shown_value(key: str, value) -> str:
    """A setting's value as the page shows it: on/off, kPa, the page's names of modes and loops."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if key == "p_supply_pa":
        return f"{value / 1e3:g}"
    if key in LABELS:
        return LABELS[key].get(value, value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def describe(settings: dict) -> str:
    """``{"p_supply_pa": 4e5, "friction": False}`` as "supply [kPa abs] 400, seal friction off"."""
    return ", ".join(f"{SETTING_WORDS.get(k, k)} {shown_value(k, v)}" for k, v in settings.items()) or "nothing"


#: What a preset or a lesson's baseline sets: everything but the session's own speed, noise seed and mystery.
SESSION_OWN = ("speed", "seed", "mystery_seed")


def complete(**changes) -> dict:
    """Every setting but :data:`SESSION_OWN`: the lab's defaults with ``changes`` (range-checked)."""
    s = checked(Settings(), **changes)
    return {f: getattr(s, f) for f in Settings.__dataclass_fields__ if f not in SESSION_OWN}


#: Complete settings: picking one leaves nothing of the previous experiment behind.
PRESETS = {
    "Fig. 4 at 1 Hz": complete(frequency_hz=1.0, kp_ma_per_nm=1.5),
    "Fig. 4 at 5 Hz": complete(frequency_hz=5.0, kp_ma_per_nm=1.5),
    "Ideal valve, 5 Hz": complete(frequency_hz=5.0, kp_ma_per_nm=1.5, valve_dynamics=False),
    "Five poses, Slotine-Li": complete(mode="trajectory", outer="slotine_li"),
    "Five poses, computed torque": complete(mode="trajectory", outer="computed_torque"),
    "Press 50 N": complete(mode="hybrid_force", force_n=50.0),
    "Press 220 N": complete(mode="hybrid_force", force_n=220.0),
}
