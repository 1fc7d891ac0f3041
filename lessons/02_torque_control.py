"""Lesson 2: Torque control — proportional vs nonlinear at 1, 2 and 5 Hz, and why the proportional law breaks."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from lab.lessons import Lesson, Objective, Step, main, torque_peak_pct

#: the objective's nonlinear peak error at 5 Hz [% of the amplitude]: the paper's K = 40/s gives about 15 %
TARGET_PCT = 12.0


def objective(engine):
    s = engine.settings
    if s.mode != "torque_sine" or s.frequency_hz < 4.9:
        return False, "Run the torque sine at 5 Hz (preset 'Fig. 4 at 5 Hz')."
    if not (s.valve_dynamics and s.driver_limit_ma == 10.0):
        return False, "Keep the realistic valve: valve dynamics on and the driver limit at 10 mA."
    pct, first = torque_peak_pct(engine)
    if pct is None:
        return False, first
    if pct >= TARGET_PCT:
        return False, f"Nonlinear peak error {pct:.0f} % of the amplitude (target < {TARGET_PCT:g} %): what does K do in (18)?"
    return (
        True,
        f"Nonlinear peak error {pct:.0f} % < {TARGET_PCT:g} %; the proportional law is at {torque_peak_pct(engine, 'proportional')[0]:.0f} %.",
    )


def headless(out: Path):
    from lab import figures
    from lab.reproduce import measured_torques
    from lab.sim import experiments as ex

    traces, peaks = {}, {}
    for f in (1, 2, 5):
        for name, kw in (("nonlinear", {}), ("proportional", {"controller": "proportional", "kp_ma_per_nm": 1.5})):
            r, _ = ex.run_torque_sine(ex.TorqueSineSettings(frequency_hz=float(f), duration_s=2.5, **kw), ex.PLANTS["bench"])
            c = r.columns
            tau = measured_torques(c)[:, 0]
            err = tau - c["tau_ref1"]
            traces[(name, f)] = (c["t"], c["tau_ref1"], tau, err)
            peaks[(name, f)] = float(np.max(np.abs(err[c["t"] >= 1.0]))) / 10.0 * 100.0
    figures.torque_tracking(traces, (1, 2, 5), 1.5, out / "fig4_torque_tracking.png")
    return [
        ("nonlinear law at 1 Hz", peaks[("nonlinear", 1)] <= 5, f"{peaks[('nonlinear', 1)]:.1f} % peak error"),
        ("nonlinear law at 5 Hz", 5 <= peaks[("nonlinear", 5)] <= 30, f"{peaks[('nonlinear', 5)]:.1f} % (the paper: about 15 %)"),
        ("proportional law fails at 5 Hz", peaks[("proportional", 5)] >= 50, f"{peaks[('proportional', 5)]:.0f} % peak error"),
    ]


LESSON = Lesson(
    number=2,
    title="Torque control",
    goals=(
        "compare the proportional law i = K_P (tau_d - tau) with the nonlinear law (17) at 1, 2 and 5 Hz",
        "explain the proportional law's failure: phase lag of the air spring, and a gain capped by the stroke ends",
        "see how the flow-model inversion (§4.4) makes the torque error decay as e^(-K t) (18)-(19)",
    ),
    steps=(
        Step(
            "Both plots run twin plants fed the same 10 N·m sine at 1 Hz. The nonlinear law (17) sets "
            "g_d = dtau_d/dt − f − K(tau − tau_d) and inverts the valve surfaces for i: with an exact model "
            "de/dt + K e = 0.",
            {"mode": "torque_sine", "frequency_hz": 1.0, "amplitude_nm": 10.0, "k_tau_per_s": 40.0, "kp_ma_per_nm": 1.5},
        ),
        Step(
            "Now 5 Hz: the proportional law (red) lags the desired torque (dashed) by tens of degrees; the nonlinear "
            "law's error grows to about 15 %, as in the paper's Fig. 4: not yet the objective. The plot shows the last "
            "three periods; drag across it to zoom in on a peak.",
            {"frequency_hz": 5.0},
        ),
        Step(
            "Raise K_P to 2 mA/(N·m): at mid-stroke it is still stable, but the reproduce sweep shows a limit cycle "
            "near the stroke ends, where V is small and the loop gain ∝ 1/V is large.",
            {"kp_ma_per_nm": 2.0},
        ),
        Step(
            "Back to K_P = 1.5 and raise the nonlinear law's K to 80/s: the error decays faster, e^(-K t) (18), "
            "so the 5 Hz peak error falls to about 10 %, with the realistic 40 Hz valve still on. The numbers are over "
            "the last 2 s: give them 2 s after a change, then press Check.",
            {"kp_ma_per_nm": 1.5, "k_tau_per_s": 80.0},
        ),
    ),
    objective=Objective(
        f"At 5 Hz with the realistic valve, bring the nonlinear law's peak error below {TARGET_PCT:g} % of the amplitude "
        "(the paper's K = 40/s gives about 15 %).",
        objective,
    ),
    questions=(
        "Why is the proportional law's best gain set at the stroke ends and not at mid-stroke?",
        "Which term of (17) compensates the air spring, and what happens at the stroke ends if it is left out?",
        "Why does the error at 5 Hz sit in quadrature with tau_d?",
    ),
    headless=headless,
    baseline={"kp_ma_per_nm": 1.5},
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
