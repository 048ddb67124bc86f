"""A PX4 airframe for the saucer, derived from the plant's hover linearization.

PX4 flies the saucer with its own controllers (``mc_att_control``, ``mc_rate_control``,
``mc_pos_control``) and its control allocator in the *Custom* geometry (``CA_AIRFRAME`` 9): one
rotor for thrust and three "control surfaces" for torque, the roll, pitch and yaw vane groups.
Everything here is computed from the same model as ``hil-design``
(:func:`controller.design.design_model`, the plant linearized at hover):

* **Torque unit.** PX4's normalized torque setpoint becomes N m through the surfaces' torque
  coefficients: ``CA_SV_CSn_TRQ_*`` = (moment of vane group n per unit command) / ``M_unit``,
  with ``M_unit`` the largest full-deflection moment of the three groups. One unit of PX4 torque
  is then ``M_unit`` N m about every axis (the allocator of the Custom geometry is a plain
  pseudo-inverse, not normalized, so the coefficients keep their meaning).
* **Trims.** ``CA_SV_CSn_TRIM`` = the hover trim of each vane group (the yaw vanes hold the
  rotor's reaction torque).
* **Thrust.** ``THR_MDL_FAC`` is fitted to the plant's steady thrust against throttle;
  ``MPC_THR_HOVER`` is the hover trim in PX4's thrust units, ``MPC_THR_MAX`` the thrust at which
  the motor reaches its torque limit, ``MPC_THR_MIN`` half the hover thrust (the vanes' moment
  scales with thrust, so half of their hover authority is kept).
* **Gains.** The per-axis PID of the design model (:func:`controller.design.pid_baseline`,
  attitude, rate and attitude integral), written in PX4's torque unit and mapped exactly onto
  PX4's cascade: attitude P, then rate P and I (the rate integral is the attitude integral plus
  the attitude). Rate D and feed-forward are zero (the design has none).
* **Limits.** Roll and pitch rates are limited to where the rotor's gyroscopic moment needs half
  of the other axis's vane authority; the horizontal speed to where the trimmed tilt stays
  within 80 % of ``MPC_TILTMAX_AIR`` and no vane trims beyond half its range; the outer loops take
  :class:`controller.law.OuterLoopGains` where PX4's ranges allow.

Run ``python -m controller.px4_airframe`` to write ``docs/px4/`` again (``--check`` compares).
No MAVLink here: the files are text for QGroundControl and PX4's start-up scripts.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from controller.design import design_model, pid_baseline
from controller.law import OuterLoopGains
from plant.params import P_JR, P_WMAX, SaucerParams, load_params
from plant.state import OMEGA, W, make_state
from plant.trim import trim
from plant.vehicle import derivative

AIRFRAME_ID = 4901
OUT_DIR = Path(__file__).resolve().parent.parent / "docs" / "px4"
FILES = {"params": "saucer.params", "hitl": f"{AIRFRAME_ID}_saucer.hil",
         "sitl": f"{AIRFRAME_ID}_none_saucer"}
AXES = ("roll", "pitch", "yaw")
_RATE = ("ROLLRATE", "PITCHRATE", "YAWRATE")
_INT_LIM = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
_ATT_P = ("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P")
# PX4's upper bounds of MC_*RATE_P (mc_rate_control_params.yaml) and MC_*_P
# (mc_att_control_params.yaml); the gains are placed inside them
RATE_P_MAX = (0.5, 0.6, 0.6)
RATE_K_MAX = 5.0
ATT_P_MAX = (12.0, 12.0, 5.0)
TILT_MAX_DEG = math.degrees(OuterLoopGains().max_tilt)


@dataclass(frozen=True)
class Param:
    """One PX4 parameter: ``kind`` is ``"int32"`` or ``"float"`` (PX4's two storage types)."""

    name: str
    value: float
    kind: str
    note: str = ""

    def text(self) -> str:
        """The value as PX4 and QGroundControl read it (no exponent, no negative zero)."""
        if self.kind == "int32":
            return str(int(self.value))
        v = 0.0 if self.value == 0 else self.value
        return f"{v:.4f}".rstrip("0").rstrip(".") if v != int(v) else f"{v:.1f}"


@dataclass(frozen=True)
class Derivation:
    """The plant figures behind the airframe (SI units unless named)."""

    vane_moment: np.ndarray  # (3, 3) N m per unit vane command; column = vane group
    torque_unit_nm: float  # N m of one unit of PX4's torque setpoint
    trq: np.ndarray  # (3, 3) CA_SV_CSn_TRQ_R/P/Y; column n = surface n
    vane_trim: np.ndarray  # (3,) hover trim of the vane commands
    throttle_hover: float
    thrust_model_factor: float  # THR_MDL_FAC
    throttle_torque_limit: float  # throttle above which the steady rotor speed stops rising
    thrust_hover_n: float
    rotor_momentum: float  # N m s at hover
    attitude_p: np.ndarray  # (3,) 1/s
    rate_k: np.ndarray  # (3,)
    rate_p: np.ndarray  # (3,) PX4 torque per rad/s, before K
    rate_i: np.ndarray  # (3,)
    rate_max_dps: np.ndarray  # (3,)
    xy_vel_max: float  # m/s
    gravity: float  # m/s^2
    design_pid: dict


def thrust_sp(throttle: float, factor: float) -> float:
    """PX4's normalized thrust for a motor signal (THR_MDL_FAC model, motor_params.c)."""
    return factor * throttle * throttle + (1.0 - factor) * throttle


def steady_rotor(params: SaucerParams, throttle: float, altitude: float = 3.0) -> tuple:
    """Steady rotor speed (rad/s) and net upward force (N) at ``throttle`` in still air, level,
    vanes centred."""
    pv = params.vector

    def spin(om):
        x = make_state(pos_ned=(0.0, 0.0, -altitude), omega_rotor=om)
        return derivative(x, np.array([throttle, 0.0, 0.0, 0.0]), np.zeros(3), pv)[OMEGA]

    top = pv[P_WMAX]
    om = top if spin(top) >= 0.0 else brentq(spin, 0.0, top, xtol=1e-10)
    x = make_state(pos_ned=(0.0, 0.0, -altitude), omega_rotor=om)
    wdot = derivative(x, np.array([throttle, 0.0, 0.0, 0.0]), np.zeros(3), pv)[W]
    return om, params.mass * (params["environment.gravity"] - wdot)


def _thrust_curve(params: SaucerParams, altitude: float) -> tuple[float, float]:
    """(THR_MDL_FAC, throttle where the motor's torque limit caps the rotor speed)."""
    # the steady rotor speed at full throttle is the motor's torque limit, if it binds
    s_lim = min(1.0, steady_rotor(params, 1.0, altitude)[0] / params.vector[P_WMAX])
    grid = np.linspace(0.05, 1.0, 39)
    s = grid[grid <= s_lim]
    t = np.array([steady_rotor(params, si, altitude)[1] for si in s])
    a, b = np.linalg.lstsq(np.c_[s * s, s], t, rcond=None)[0]
    return float(np.clip(a / (a + b), 0.0, 1.0)), s_lim


def _cascade(kp: float, ki: float, kd: float) -> tuple[float, float, float]:
    """PID on attitude (u = -kp e - ki int e - kd rate) as PX4's cascade: attitude P ``ka``
    feeding a rate PI (``kr``, ``kri``): kr = kd, kr ka + kri = kp, kri ka = ki."""
    disc = kp * kp - 4.0 * kd * ki
    if disc < 0:
        raise ValueError("this PID has no exact attitude-P / rate-PI form (complex root)")
    ka = (kp + math.sqrt(disc)) / (2.0 * kd)  # the faster attitude loop, the smaller rate I
    return ka, kd, ki / ka


def derive(params: SaucerParams, altitude: float = 3.0) -> Derivation:
    """Compute the airframe's figures from the hover linearization of ``params``."""
    m = design_model(params, altitude)
    moment = params.inertia @ m.B2[3:6, :]
    unit = float(np.max(np.abs(np.diag(moment))))
    trq = moment / unit
    factor, s_lim = _thrust_curve(params, altitude)
    pid = pid_baseline(m)
    att_p, rate_k, rate_kp, rate_ki = (np.zeros(3) for _ in range(4))
    for i in range(3):
        scale = trq[i, i]  # vane-command gains to PX4 torque-unit gains
        att_p[i], rate_kp[i], rate_ki[i] = _cascade(pid["kp"][i] * scale, pid["ki"][i] * scale,
                                                    pid["kd"][i] * scale)
        # MC_*RATE_K carries what MC_*RATE_P cannot: P at most 80 % of its PX4 maximum
        rate_k[i] = min(RATE_K_MAX, max(1.0, math.ceil(rate_kp[i] / (0.8 * RATE_P_MAX[i]) * 2) / 2))
    rate_k[0] = rate_k[1] = max(rate_k[0], rate_k[1])  # one K for the symmetric axes
    h = params.vector[P_JR] * m.x0[OMEGA]
    rp_max = math.degrees(0.5 * min(moment[0, 0], moment[1, 1]) / h)
    yaw_max = 45.0
    return Derivation(
        vane_moment=moment, torque_unit_nm=unit, trq=trq, vane_trim=m.u0[1:].copy(),
        throttle_hover=float(m.u0[0]), thrust_model_factor=factor, throttle_torque_limit=s_lim,
        thrust_hover_n=steady_rotor(params, float(m.u0[0]), altitude)[1],
        rotor_momentum=h, attitude_p=att_p, rate_k=rate_k, rate_p=rate_kp / rate_k,
        rate_i=rate_ki / rate_k,
        rate_max_dps=np.array([rp_max, rp_max, yaw_max]), xy_vel_max=_speed_limit(params),
        gravity=params["environment.gravity"], design_pid=pid)


def _speed_limit(params: SaucerParams) -> float:
    """Largest whole m/s of level flight whose trim keeps the tilt within 80 % of the tilt limit
    and every vane trim within half its range."""
    best = 1.0
    for v in range(1, 21):
        tr = trim(params, vel_ned=(float(v), 0.0, 0.0), altitude=10.0)
        if tr.tilt_deg > 0.8 * TILT_MAX_DEG or np.max(np.abs(tr.u[1:])) > 0.5:
            break
        best = float(v)
    return best


def parameters(d: Derivation, target: str) -> list[Param]:
    """The parameter set for ``target``: ``"hitl"`` (a Pixhawk with SYS_HITL), ``"sitl"`` (PX4
    SITL on simulator_mavlink) or ``"params"`` (the QGroundControl file, HITL)."""
    if target not in FILES:
        raise ValueError(f"unknown target {target!r} (one of {sorted(FILES)})")
    og = OuterLoopGains()
    f = round(d.thrust_model_factor, 2)  # as PX4 will use it
    hover = thrust_sp(d.throttle_hover, f)
    out: list[Param] = []
    add = out.append
    if target in ("hitl", "params"):
        add(Param("SYS_HITL", 1, "int32", "HITL on the next boot"))
        add(Param("CBRK_SUPPLY_CHK", 894281, "int32", "no flight battery on the bench"))
        add(Param("CBRK_IO_SAFETY", 22027, "int32", "no safety switch"))
        add(Param("CBRK_USB_CHK", 197848, "int32", "fly with USB connected (the HIL link)"))
        add(Param("COM_RC_IN_MODE", 1, "int32", "joystick (QGroundControl) only, no RC"))
    add(Param("CA_AIRFRAME", 9, "int32", "Custom: rotors plus torque surfaces"))
    add(Param("CA_ROTOR_COUNT", 1, "int32"))
    for axis, v in zip("XYZ", (0.0, 0.0, 0.0), strict=True):
        add(Param(f"CA_ROTOR0_P{axis}", v, "float", "on the thrust axis: no moment"))
    for axis, v in zip("XYZ", (0.0, 0.0, -1.0), strict=True):
        add(Param(f"CA_ROTOR0_A{axis}", v, "float", "thrust along -z body"))
    add(Param("CA_ROTOR0_CT", 1.0, "float", "the allocator rescales thrust to 0..1"))
    add(Param("CA_ROTOR0_KM", 0.0, "float", "unused by Custom (propeller torque off); the yaw "
                                           "vane trim holds the reaction torque"))
    add(Param("CA_SV_CS_COUNT", 3, "int32", "roll, pitch, yaw vane groups"))
    for n, axis in enumerate(AXES):
        add(Param(f"CA_SV_CS{n}_TYPE", 12, "int32", f"Custom: the {axis} vanes"))
        for row, suffix in enumerate("RPY"):
            moment = float(d.vane_moment[row, n])
            moment = 0.0 if abs(moment) < 5e-4 else moment
            add(Param(f"CA_SV_CS{n}_TRQ_{suffix}", round(float(d.trq[row, n]), 3) + 0.0, "float",
                      f"{moment:.3f} N m per unit / {d.torque_unit_nm:.3f} N m"))
        add(Param(f"CA_SV_CS{n}_TRIM", round(float(d.vane_trim[n]), 2), "float",
                  "hover trim"))
    func = "HIL_ACT_FUNC" if target in ("hitl", "params") else "PWM_MAIN_FUNC"
    for ch, (fn, what) in enumerate(((101, "Motor 1: rotor throttle"), (201, "Servo 1: roll"),
                                     (202, "Servo 2: pitch"), (203, "Servo 3: yaw")), start=1):
        add(Param(f"{func}{ch}", fn, "int32", f"controls[{ch - 1}] {what}"))
    add(Param("THR_MDL_FAC", round(f, 2), "float", "steady thrust ~ throttle^2"))
    for i in range(3):
        r = _RATE[i]
        add(Param(f"MC_{r}_K", d.rate_k[i], "float"))
        add(Param(f"MC_{r}_P", round(float(d.rate_p[i]), 3), "float",
                  f"K*P = {d.rate_k[i] * d.rate_p[i]:.3f} torque per rad/s"))
        add(Param(f"MC_{r}_I", round(float(d.rate_i[i]), 3), "float"))
        add(Param(f"MC_{r}_D", 0.0, "float", "the design has no rate derivative"))
        add(Param(f"MC_{r}_FF", 0.0, "float"))
        add(Param(_INT_LIM[i], round(0.5 * float(d.trq[i, i]), 2), "float",
                  "half of the axis's vane authority"))
        add(Param(_ATT_P[i], round(float(d.attitude_p[i]), 2), "float"))
    add(Param("MC_YAW_WEIGHT", 1.0, "float", "yaw has vanes of its own"))
    add(Param("MC_YAW_TQ_CUTOFF", 0.0, "float", "no yaw torque filter (meant for rotor yaw)"))
    for r, v in zip(_RATE, d.rate_max_dps, strict=True):
        add(Param(f"MC_{r}_MAX", round(float(v), 1), "float", "deg/s"))
    add(Param("MPC_THR_HOVER", round(hover, 3), "float",
              f"throttle {d.throttle_hover:.4f} in PX4 thrust units"))
    add(Param("MPC_THR_MIN", max(0.05, round(0.5 * hover, 2)), "float"))
    add(Param("MPC_THR_MAX", round(min(1.0, thrust_sp(d.throttle_torque_limit, f)), 2), "float",
              f"motor torque limit at throttle {d.throttle_torque_limit:.2f}"))
    add(Param("MPC_TILTMAX_AIR", round(TILT_MAX_DEG, 1), "float", "deg, as hil-fc"))
    add(Param("MPC_XY_VEL_MAX", d.xy_vel_max, "float", "m/s"))
    add(Param("MPC_XY_CRUISE", max(3.0, math.floor(0.7 * d.xy_vel_max)), "float", "m/s"))
    acc = d.gravity * math.tan(math.radians(TILT_MAX_DEG / 2))
    add(Param("MPC_ACC_HOR", max(2.0, round(acc, 1)), "float", "m/s^2 at half the tilt limit"))
    add(Param("MPC_Z_VEL_MAX_UP", 2.0, "float", "m/s"))
    add(Param("MPC_Z_VEL_MAX_DN", 1.0, "float", "m/s, slow into the duct's own wake"))
    add(Param("MPC_Z_V_AUTO_UP", 1.5, "float", "m/s"))
    add(Param("MPC_Z_V_AUTO_DN", 1.0, "float", "m/s"))
    add(Param("MPC_TKO_SPEED", 1.0, "float", "m/s"))
    add(Param("MPC_LAND_SPEED", 0.7, "float", "m/s"))
    add(Param("MPC_XY_P", og.pos_p, "float", "as hil-fc"))
    add(Param("MPC_XY_VEL_P_ACC", max(1.2, og.vel_p), "float",
              f"hil-fc {og.vel_p:.1f}; PX4's minimum 1.2"))
    add(Param("MPC_XY_VEL_I_ACC", og.vel_i, "float", "as hil-fc"))
    add(Param("MPC_XY_VEL_D_ACC", 0.1, "float", "hil-fc 0; PX4's minimum 0.1"))
    add(Param("MPC_Z_P", og.alt_p, "float", "as hil-fc"))
    add(Param("MPC_Z_VEL_P_ACC", og.vz_p, "float", "as hil-fc"))
    add(Param("MPC_Z_VEL_I_ACC", og.vz_i, "float", "as hil-fc"))
    add(Param("MPC_Z_VEL_D_ACC", 0.0, "float"))
    return out


def _header(d: Derivation, params: SaucerParams, comment: str) -> list[str]:
    src = Path(params.source_file).name if params.source_file else "<params>"
    lines = [
        f"Saucer ducted fan, generated by controller/px4_airframe.py from {src}: do not edit,",
        "run `python -m controller.px4_airframe` again (docs/px4.md explains every value).",
        f"Torque unit {d.torque_unit_nm:.3f} N m; hover throttle {d.throttle_hover:.4f} "
        f"({d.thrust_hover_n:.1f} N).",
        "Channel map of docs/architecture.md: controls[0] throttle, controls[1] roll vanes,",
        "controls[2] pitch vanes, controls[3] yaw vanes.",
    ]
    return [f"{comment} {line}".rstrip() for line in lines]


def qgc_params_text(d: Derivation, params: SaucerParams) -> str:
    """The QGroundControl parameter file (Parameters > Tools > Load from file)."""
    lines = ["# Onboard parameters for Vehicle 1", "#", *_header(d, params, "#"), "#",
             "# Vehicle-Id Component-Id Name Value Type"]
    for p in parameters(d, "params"):
        lines.append(f"1\t1\t{p.name}\t{p.text()}\t{6 if p.kind == 'int32' else 9}")
    return "\n".join(lines) + "\n"


def airframe_text(d: Derivation, params: SaucerParams, target: str) -> str:
    """A PX4 airframe script: ``"hitl"`` for ROMFS/px4fmu_common/init.d/airframes, ``"sitl"``
    for init.d-posix/airframes."""
    name = "HIL Saucer ducted fan" if target == "hitl" else "Saucer ducted fan SITL"
    lines = ["#!/bin/sh", "#", f"# @name {name}", "#", "# @type Simulation", "# @class Copter",
             "#"]
    if target == "hitl":
        lines += ["# @board px4_fmu-v2 exclude", "#"]
    lines += [*_header(d, params, "#"), "#", "", ". ${R}etc/init.d/rc.mc_defaults", ""]
    for p in parameters(d, target):
        verb = "set" if p.name == "SYS_HITL" else "set-default"
        if p.note:
            lines.append(f"# {p.note}")
        lines.append(f"param {verb} {p.name} {p.text()}")
    return "\n".join(lines) + "\n"


def render(params: SaucerParams | None = None) -> dict[str, str]:
    """File name -> text of the three airframe files."""
    params = params or load_params()
    d = derive(params)
    return {FILES["params"]: qgc_params_text(d, params),
            FILES["hitl"]: airframe_text(d, params, "hitl"),
            FILES["sitl"]: airframe_text(d, params, "sitl")}


def main(argv: list[str] | None = None) -> int:
    """``python -m controller.px4_airframe [--out DIR] [--check] [--params FILE]``."""
    ap = argparse.ArgumentParser(prog="python -m controller.px4_airframe",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT_DIR, help="folder (default docs/px4)")
    ap.add_argument("--params", help="vehicle parameter file (default: the paper's)")
    ap.add_argument("--check", action="store_true",
                    help="compare with the files in --out instead of writing them")
    args = ap.parse_args(argv)
    files = render(load_params(args.params))
    stale = []
    for name, text in files.items():
        path = args.out / name
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(path))
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path}")
    if stale:
        print("stale: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


__all__ = ["AIRFRAME_ID", "Derivation", "Param", "derive", "parameters", "render",
           "qgc_params_text", "airframe_text", "thrust_sp", "steady_rotor"]

if __name__ == "__main__":
    raise SystemExit(main())
