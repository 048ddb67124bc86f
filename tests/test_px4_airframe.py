"""The PX4 airframe in docs/px4/ against PX4's own parameter definitions and against our plant.

``PX4_DEFINITIONS`` holds every parameter name the airframe files use, with the type and range
PX4 defines for it, read from PX4's source (the file and the commit read are named; PX4's
parameter files are ``module.yaml``/``*_params.yaml`` or ``*_params.c``). A name that is not in
the table, a value of the wrong type, out of range or outside an enum fails.

The allocation check rebuilds PX4's control allocator for the Custom geometry from the files
(effectiveness matrix of ActuatorEffectivenessRotors/ControlSurfaces with the propeller torque
that ActuatorEffectivenessCustom switches off, the pseudo-inverse and thrust scaling of
ControlAllocationPseudoInverse, the trim offset of ControlAllocation, the THR_MDL_FAC motor
model, the HIL_ACT_FUNCn output functions) and sends PX4's torque and thrust commands through the
plant's linearization at hover (plant/linearize.py, the 17-state model, not the design model the
generator used).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PX4_DIR = ROOT / "docs" / "px4"
PARAMS_FILE = PX4_DIR / "saucer.params"
HITL_FILE = PX4_DIR / "4901_saucer.hil"
SITL_FILE = PX4_DIR / "4901_none_saucer"

# --- PX4's definitions, as read (name: (type, min, max, enum values or None, source)) ---------

_CA = "src/modules/control_allocator/module.yaml @00f285ea"
_RATE = "src/modules/mc_rate_control/mc_rate_control_params.yaml @0227117f"
_ATT = "src/modules/mc_att_control/mc_att_control_params.yaml @29b5fbef"
_LIM = "src/modules/mc_pos_control/multicopter_position_control_limits_params.yaml @0d67d76a"
_POS = "src/modules/mc_pos_control/multicopter_position_control_params.yaml @3f37953f"
_GAIN = "src/modules/mc_pos_control/multicopter_position_control_gain_params.yaml @2c9fc038"
_AUTO = "src/modules/mc_pos_control/multicopter_autonomous_params.yaml @27a05b2c"
_TKO = "src/modules/mc_pos_control/multicopter_takeoff_land_params.yaml @149d4358"
_MOTOR = "src/lib/mixer_module/motor_params.c (v1.13 text)"
_OUT = ("src/modules/simulation/pwm_out_sim/module_{}.yaml (16 channels) with "
        "src/lib/mixer_module/output_functions.yaml @25ab311a")
_SYS = "src/lib/systemlib/system_params.c"
_CBRK = "src/lib/circuit_breaker/circuit_breaker_params.c"
_COM = "src/modules/commander/commander_params.c"
INF = math.inf
# output_functions.yaml: Disabled 0, Constant_Min 1, Constant_Max 2, Motor 101-108, Servo 201-208
OUTPUT_FUNCTIONS = frozenset({0, 1, 2, *range(101, 109), *range(201, 209)})

PX4_DEFINITIONS: dict[str, tuple[str, float, float, frozenset | None, str]] = {
    "CA_AIRFRAME": ("int32", 0, 9, frozenset(range(10)), _CA),  # 9 = Custom (newer add 10+)
    "CA_ROTOR_COUNT": ("int32", 0, 8, frozenset(range(9)), _CA),
    "CA_SV_CS_COUNT": ("int32", 0, 8, frozenset(range(9)), _CA),
    "THR_MDL_FAC": ("float", 0.0, 1.0, None, _MOTOR),
    "SYS_HITL": ("int32", -1, 2, frozenset({-1, 0, 1, 2}), _SYS),
    "CBRK_SUPPLY_CHK": ("int32", 0, 894281, None, _CBRK),
    "CBRK_IO_SAFETY": ("int32", 0, 22027, None, _CBRK),
    "CBRK_USB_CHK": ("int32", 0, 197848, None, _CBRK),
    "COM_RC_IN_MODE": ("int32", 0, 4, frozenset(range(5)), _COM),
    "MC_ROLLRATE_P": ("float", 0.01, 0.5, None, _RATE),
    "MC_ROLLRATE_I": ("float", 0.0, INF, None, _RATE),
    "MC_ROLLRATE_D": ("float", 0.0, 0.01, None, _RATE),
    "MC_ROLLRATE_FF": ("float", 0.0, INF, None, _RATE),
    "MC_ROLLRATE_K": ("float", 0.01, 5.0, None, _RATE),
    "MC_RR_INT_LIM": ("float", 0.0, INF, None, _RATE),
    "MC_PITCHRATE_P": ("float", 0.01, 0.6, None, _RATE),
    "MC_PITCHRATE_I": ("float", 0.0, INF, None, _RATE),
    "MC_PITCHRATE_D": ("float", 0.0, INF, None, _RATE),
    "MC_PITCHRATE_FF": ("float", 0.0, INF, None, _RATE),
    "MC_PITCHRATE_K": ("float", 0.01, 5.0, None, _RATE),
    "MC_PR_INT_LIM": ("float", 0.0, INF, None, _RATE),
    "MC_YAWRATE_P": ("float", 0.0, 0.6, None, _RATE),
    "MC_YAWRATE_I": ("float", 0.0, INF, None, _RATE),
    "MC_YAWRATE_D": ("float", 0.0, INF, None, _RATE),
    "MC_YAWRATE_FF": ("float", 0.0, INF, None, _RATE),
    "MC_YAWRATE_K": ("float", 0.01, 5.0, None, _RATE),
    "MC_YR_INT_LIM": ("float", 0.0, INF, None, _RATE),
    "MC_YAW_TQ_CUTOFF": ("float", 0.0, 10.0, None, _RATE),
    "MC_ROLL_P": ("float", 0.0, 12.0, None, _ATT),
    "MC_PITCH_P": ("float", 0.0, 12.0, None, _ATT),
    "MC_YAW_P": ("float", 0.0, 5.0, None, _ATT),
    "MC_YAW_WEIGHT": ("float", 0.0, 1.0, None, _ATT),
    "MC_ROLLRATE_MAX": ("float", 0.0, 1800.0, None, _ATT),
    "MC_PITCHRATE_MAX": ("float", 0.0, 1800.0, None, _ATT),
    "MC_YAWRATE_MAX": ("float", 0.0, 1800.0, None, _ATT),
    "MPC_XY_VEL_MAX": ("float", 0.0, 20.0, None, _LIM),
    "MPC_Z_VEL_MAX_UP": ("float", 0.5, 8.0, None, _LIM),
    "MPC_Z_VEL_MAX_DN": ("float", 0.5, 4.0, None, _LIM),
    "MPC_TILTMAX_AIR": ("float", 20.0, 89.0, None, _LIM),
    "MPC_THR_MIN": ("float", 0.05, 0.5, None, _LIM),
    "MPC_THR_MAX": ("float", 0.0, 1.0, None, _LIM),
    "MPC_THR_HOVER": ("float", 0.1, 0.8, None, _POS),
    "MPC_Z_P": ("float", 0.1, 1.5, None, _GAIN),
    "MPC_XY_P": ("float", 0.0, 2.0, None, _GAIN),
    "MPC_Z_VEL_P_ACC": ("float", 2.0, 15.0, None, _GAIN),
    "MPC_XY_VEL_P_ACC": ("float", 1.2, 5.0, None, _GAIN),
    "MPC_Z_VEL_I_ACC": ("float", 0.2, 3.0, None, _GAIN),
    "MPC_XY_VEL_I_ACC": ("float", 0.0, 60.0, None, _GAIN),
    "MPC_Z_VEL_D_ACC": ("float", 0.0, 2.0, None, _GAIN),
    "MPC_XY_VEL_D_ACC": ("float", 0.1, 2.0, None, _GAIN),
    "MPC_XY_CRUISE": ("float", 3.0, 20.0, None, _AUTO),
    "MPC_Z_V_AUTO_UP": ("float", 0.5, 8.0, None, _AUTO),
    "MPC_Z_V_AUTO_DN": ("float", 0.5, 4.0, None, _AUTO),
    "MPC_ACC_HOR": ("float", 2.0, 15.0, None, _AUTO),
    "MPC_TKO_SPEED": ("float", 1.0, 5.0, None, _TKO),
    "MPC_LAND_SPEED": ("float", 0.6, INF, None, _TKO),
}
for _i in range(8):  # CA_ROTOR${i}_* and CA_SV_CS${i}_*: num_instances 8 (max_num_*), from 0
    for _c in "XYZ":
        PX4_DEFINITIONS[f"CA_ROTOR{_i}_P{_c}"] = ("float", -100.0, 100.0, None, _CA)
        PX4_DEFINITIONS[f"CA_ROTOR{_i}_A{_c}"] = ("float", -100.0, 100.0, None, _CA)
    PX4_DEFINITIONS[f"CA_ROTOR{_i}_CT"] = ("float", 0.0, 100.0, None, _CA)
    PX4_DEFINITIONS[f"CA_ROTOR{_i}_KM"] = ("float", -1.0, 1.0, None, _CA)
    # enum 1 Left Aileron ... 12 Custom
    PX4_DEFINITIONS[f"CA_SV_CS{_i}_TYPE"] = ("int32", 1, 12, frozenset(range(1, 13)), _CA)
    for _a in "RPY":
        PX4_DEFINITIONS[f"CA_SV_CS{_i}_TRQ_{_a}"] = ("float", -INF, INF, None, _CA)
    PX4_DEFINITIONS[f"CA_SV_CS{_i}_TRIM"] = ("float", -1.0, 1.0, None, _CA)
for _ch in range(1, 17):  # output groups HIL_ACT (module_hil) and PWM_MAIN (module_sim)
    PX4_DEFINITIONS[f"HIL_ACT_FUNC{_ch}"] = ("int32", 0, 208, OUTPUT_FUNCTIONS, _OUT.format("hil"))
    PX4_DEFINITIONS[f"PWM_MAIN_FUNC{_ch}"] = ("int32", 0, 208, OUTPUT_FUNCTIONS,
                                              _OUT.format("sim"))

_INT = re.compile(r"-?\d+")
_FLOAT = re.compile(r"-?(\d+\.?\d*|\.\d+)")
_QGC_TYPE = {6: "int32", 9: "float"}  # MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32


def parse_qgc(text: str) -> dict[str, tuple[str, str | None]]:
    """QGroundControl's parameter file: name -> (value text, declared type)."""
    out = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 5:
            raise ValueError(f"line {n}: expected 5 tab-separated fields, got {line!r}")
        _sys, _comp, name, value, kind = fields
        if name in out:
            raise ValueError(f"line {n}: {name} given twice")
        out[name] = (value, _QGC_TYPE.get(int(kind), f"type {kind}"))
    return out


def parse_script(text: str) -> dict[str, tuple[str, str | None]]:
    """A PX4 airframe script: name -> (value text, None). Only comments, the rc.mc_defaults
    include and ``param set``/``param set-default`` lines are allowed."""
    out = {}
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#") or s == ". ${R}etc/init.d/rc.mc_defaults":
            continue
        m = re.fullmatch(r"param (set|set-default) (\S+) (\S+)", s)
        if m is None:
            raise ValueError(f"line {n}: not a parameter line: {line!r}")
        if m.group(2) in out:
            raise ValueError(f"line {n}: {m.group(2)} given twice")
        out[m.group(2)] = (m.group(3), None)
    return out


def px4_errors(values: dict[str, tuple[str, str | None]]) -> list[str]:
    """Every way ``values`` disagrees with PX4's definitions (empty when all is well)."""
    errors = []
    for name, (text, declared) in values.items():
        if name not in PX4_DEFINITIONS:
            errors.append(f"{name}: not a PX4 parameter in the verified table")
            continue
        kind, lo, hi, enum, src = PX4_DEFINITIONS[name]
        if declared is not None and declared != kind:
            errors.append(f"{name}: declared {declared}, PX4 defines {kind} ({src})")
        pattern = _INT if kind == "int32" else _FLOAT
        if not pattern.fullmatch(text):
            errors.append(f"{name}: {text!r} is not a {kind} ({src})")
            continue
        v = float(text)
        if not lo <= v <= hi:
            errors.append(f"{name}: {v} outside PX4's range [{lo}, {hi}] ({src})")
        if enum is not None and int(v) not in enum:
            errors.append(f"{name}: {int(v)} is not one of PX4's values ({src})")
    return errors


def _load(path: Path) -> dict[str, float]:
    parse = parse_qgc if path.suffix == ".params" else parse_script
    return {k: float(v) for k, (v, _) in parse(path.read_text()).items()}


# --- the files against PX4's definitions -----------------------------------------------------

@pytest.mark.parametrize("path", [PARAMS_FILE, HITL_FILE, SITL_FILE], ids=lambda p: p.name)
def test_every_parameter_is_px4s(path):
    parse = parse_qgc if path.suffix == ".params" else parse_script
    values = parse(path.read_text())
    assert len(values) > 60
    assert px4_errors(values) == []


@pytest.mark.parametrize("old, new, expect", [
    ("MC_ROLLRATE_P", "MC_ROLRATE_P", "not a PX4 parameter"),  # misspelled
    ("CA_AIRFRAME\t9\t6", "CA_AIRFRAME\t9.5\t6", "is not a int32"),
    ("CA_AIRFRAME\t9\t6", "CA_AIRFRAME\t9\t9", "declared float"),
    ("MC_ROLL_P\t4.56\t9", "MC_ROLL_P\t13.0\t9", "outside PX4's range"),
    ("CA_SV_CS0_TYPE\t12\t6", "CA_SV_CS0_TYPE\t0\t6", "outside PX4's range"),
    ("HIL_ACT_FUNC2\t201\t6", "HIL_ACT_FUNC2\t150\t6", "not one of PX4's values"),
])
def test_the_check_catches_bad_parameters(old, new, expect):
    text = PARAMS_FILE.read_text()
    assert old in text
    errors = px4_errors(parse_qgc(text.replace(old, new)))
    assert errors and expect in errors[0]


def test_scripts_refuse_other_commands():
    with pytest.raises(ValueError, match="not a parameter line"):
        parse_script(HITL_FILE.read_text() + "param set MC_ROLL_P\n")
    with pytest.raises(ValueError, match="given twice"):
        parse_script(SITL_FILE.read_text() + "param set-default MC_ROLL_P 4\n")


def test_hitl_and_sitl_differ_only_in_hitl_settings():
    hitl, sitl, qgc = _load(HITL_FILE), _load(SITL_FILE), _load(PARAMS_FILE)
    assert hitl == qgc
    hil_only = {"SYS_HITL", "CBRK_SUPPLY_CHK", "CBRK_IO_SAFETY", "CBRK_USB_CHK", "COM_RC_IN_MODE"}
    outputs = {k.replace("HIL_ACT_", "PWM_MAIN_"): v for k, v in hitl.items()
               if k.startswith("HIL_ACT_FUNC")}
    rest = {k: v for k, v in hitl.items() if k not in hil_only and "HIL_ACT_" not in k}
    assert sitl == {**rest, **outputs}
    assert hitl["SYS_HITL"] == 1
    assert "param set SYS_HITL 1" in HITL_FILE.read_text()


def test_files_are_generated_from_the_current_plant():
    from controller.px4_airframe import render

    stale = [name for name, text in render().items() if (PX4_DIR / name).read_text() != text]
    assert not stale, (f"{stale} differ from the plant's derivation: run "
                       "`python -m controller.px4_airframe` and commit docs/px4/")


# --- PX4's allocation through the plant ------------------------------------------------------

def px4_effectiveness(p: dict[str, float]) -> tuple[np.ndarray, int]:
    """PX4's 6 x n effectiveness matrix (roll, pitch, yaw torque; thrust x, y, z) for the
    Custom geometry, and the number of motors (motors first, then servos)."""
    cols = []
    n_rot = int(p["CA_ROTOR_COUNT"])
    for i in range(n_rot):
        axis = np.array([p[f"CA_ROTOR{i}_A{c}"] for c in "XYZ"])
        axis /= np.linalg.norm(axis)
        pos = np.array([p[f"CA_ROTOR{i}_P{c}"] for c in "XYZ"])
        ct = p[f"CA_ROTOR{i}_CT"]
        km = 0.0  # ActuatorEffectivenessCustom: enablePropellerTorque(false)
        cols.append(np.r_[ct * np.cross(pos, axis) - ct * km * axis, ct * axis])
    for n in range(int(p["CA_SV_CS_COUNT"])):
        cols.append(np.r_[[p[f"CA_SV_CS{n}_TRQ_{a}"] for a in "RPY"], 0.0, 0.0, 0.0])
    return np.column_stack(cols), n_rot


class Px4Allocator:
    """PX4's control allocator and output functions for the Custom geometry of ``p``."""

    def __init__(self, p: dict[str, float]) -> None:
        b, self.n_rot = px4_effectiveness(p)
        mix = np.linalg.pinv(b)
        # ControlAllocationPseudoInverse: roll/pitch/yaw scale 1 without normalize_rpy (Custom);
        # thrust columns divided by the mean norm of the non-zero thrust rows
        norms = np.linalg.norm(mix[:, 3:6], axis=1)
        mix[:, 3:6] /= norms.sum() / np.count_nonzero(norms > 1e-7)
        mix[np.abs(mix) < 1e-3] = 0.0
        self.mix = mix
        n_cs = b.shape[1] - self.n_rot
        self.trim = np.r_[np.zeros(self.n_rot), [p[f"CA_SV_CS{n}_TRIM"] for n in range(n_cs)]]
        self.factor = p["THR_MDL_FAC"]
        self.functions = [int(p.get(f"HIL_ACT_FUNC{ch}", 0)) for ch in range(1, 17)]

    def controls(self, setpoint: np.ndarray) -> np.ndarray:
        """HIL_ACTUATOR_CONTROLS controls[0..15] for a torque and thrust setpoint."""
        act = self.trim + self.mix @ setpoint
        motors = np.clip(act[:self.n_rot], 0.0, 1.0)
        servos = np.clip(act[self.n_rot:], -1.0, 1.0)
        f = self.factor
        if f > 0:  # FunctionMotors: signal from rel_thrust = f s^2 + (1 - f) s
            motors = (-(1 - f) + np.sqrt((1 - f) ** 2 + 4 * f * motors)) / (2 * f)
        out = np.zeros(16)
        for ch, fn in enumerate(self.functions):
            if 101 <= fn <= 108:
                out[ch] = motors[fn - 101]
            elif 201 <= fn <= 208:
                out[ch] = servos[fn - 201]
        return out


def px4_allocate(p: dict[str, float], setpoint: np.ndarray) -> np.ndarray:
    """HIL_ACTUATOR_CONTROLS controls[0..15] for a torque and thrust setpoint (PX4 units)."""
    return Px4Allocator(p).controls(setpoint)


@pytest.fixture(scope="module")
def plant_hover(paper_params):
    """The plant's moment per unit vane command (3 x 3, N m) and vertical force per unit
    throttle (N) at the hover trim, from the 17-state linearization."""
    from plant.linearize import linearize
    from plant.params import P_DMAX
    from plant.trim import trim

    tr = trim(paper_params, altitude=3.0)
    lm = linearize(paper_params, tr.x, tr.u)
    dmax = paper_params.vector[P_DMAX]
    moment = paper_params.inertia @ lm.A[10:13, 14:17] * dmax
    # steady rotor speed follows the throttle (omega = throttle * omega_max below the limit)
    from plant.params import P_WMAX

    lift = -paper_params.mass * lm.A[5, 13] * paper_params.vector[P_WMAX]
    return tr, moment, lift


def _torque_unit() -> float:
    m = re.search(r"Torque unit ([\d.]+) N m", PARAMS_FILE.read_text())
    return float(m.group(1))


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
@pytest.mark.parametrize("tau", [0.15, -0.15])
def test_px4_torque_commands_move_the_right_vanes(axis, tau, plant_hover):
    tr, moment, _ = plant_hover
    p = _load(PARAMS_FILE)
    hover = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -p["MPC_THR_HOVER"]]
    sp = hover.copy()
    sp[axis] = tau
    du = px4_allocate(p, sp)[:4] - px4_allocate(p, hover)[:4]
    assert du[0] == pytest.approx(0.0, abs=1e-9)  # the rotor does not take part
    assert np.count_nonzero(np.abs(du[1:]) > 1e-9) == 1
    assert np.sign(du[1 + axis]) == np.sign(tau)  # channel 1 + axis: the axis's own vanes
    m = moment @ du[1:]
    unit = _torque_unit()
    assert np.sign(m[axis]) == np.sign(tau)
    assert m[axis] / tau == pytest.approx(unit, rel=0.02)  # one torque unit, every axis
    others = np.delete(m, axis)
    assert np.all(np.abs(others) < 0.01 * unit * abs(tau))


def test_px4_thrust_command_hovers_and_climbs(plant_hover, paper_params):
    tr, _, lift = plant_hover
    p = _load(PARAMS_FILE)
    hover = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -p["MPC_THR_HOVER"]]
    u = px4_allocate(p, hover)
    assert u[0] == pytest.approx(tr.u[0], rel=0.005)  # MPC_THR_HOVER is the hover throttle
    more = hover.copy()
    more[5] -= 0.01  # thrust setpoint z is negative upwards
    up = px4_allocate(p, more)[0] - u[0]
    assert up > 0 and lift * up > 0
    # THR_MDL_FAC: a thrust step is the same share of the hover thrust (to the linearization)
    assert lift * up == pytest.approx(paper_params.mass * 9.80665 * 0.01 / p["MPC_THR_HOVER"],
                                      rel=0.02)


def test_zero_torque_holds_the_hover_trim(plant_hover):
    tr, moment, _ = plant_hover
    p = _load(PARAMS_FILE)
    u = px4_allocate(p, np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -p["MPC_THR_HOVER"]])
    residual = moment @ (u[1:4] - tr.u[1:])  # the trims are rounded to PX4's two decimals
    assert np.all(np.abs(residual) < 0.01 * _torque_unit())


# --- PX4's cascade on the design model --------------------------------------------------------

def px4_cascade_gain(p: dict[str, float]) -> np.ndarray:
    """PX4's attitude P and rate PI, with the allocation, as u = K x on the design state
    (phi theta psi p q r and their attitude integrals; vane commands)."""
    k = np.zeros((3, 9))
    for i, (rate, att, a) in enumerate(zip(("ROLLRATE", "PITCHRATE", "YAWRATE"),
                                           ("ROLL", "PITCH", "YAW"), "RPY", strict=True)):
        trq = p[f"CA_SV_CS{i}_TRQ_{a}"]
        kr = p[f"MC_{rate}_K"] * p[f"MC_{rate}_P"]
        ki = p[f"MC_{rate}_K"] * p[f"MC_{rate}_I"]
        ka = p[f"MC_{att}_P"]
        # tau = kr (ka (sp - att) - rate) + ki int(ka (sp - att) - rate); int(rate) = att
        k[i, i] = -(kr * ka + ki) / trq
        k[i, 3 + i] = -kr / trq
        k[i, 6 + i] = -ki * ka / trq
    return k


def test_px4_gains_stabilize_the_design_model_and_its_box(paper_params):
    from controller.design import (
        DesignWeights,
        design_model,
        full_loop_max_real,
        vertex_params,
    )

    k = px4_cascade_gain(_load(PARAMS_FILE))
    nominal = design_model(paper_params)
    worst = []
    for m in [nominal, *(design_model(v) for v in vertex_params(paper_params, DesignWeights()))]:
        worst.append(np.max(np.linalg.eigvals(m.A + m.B2 @ k).real))
    assert max(worst) < -0.1
    # with the servos, the rotor lag and the full coupling of the 16-state model
    assert full_loop_max_real(nominal, k, paper_params) < -0.1


def test_a_reversed_or_misplaced_surface_is_caught(plant_hover):
    """The sign check above would fail on a reversed coefficient or a swapped output."""
    _, moment, _ = plant_hover
    p = _load(PARAMS_FILE)
    hover = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -p["MPC_THR_HOVER"]]
    roll = hover + np.r_[0.15, 0.0, 0.0, 0.0, 0.0, 0.0]
    reversed_ = {**p, "CA_SV_CS0_TRQ_R": -p["CA_SV_CS0_TRQ_R"]}
    m = moment @ (px4_allocate(reversed_, roll) - px4_allocate(reversed_, hover))[1:4]
    assert m[0] < 0
    swapped = {**p, "HIL_ACT_FUNC2": 202, "HIL_ACT_FUNC3": 201}
    m = moment @ (px4_allocate(swapped, roll) - px4_allocate(swapped, hover))[1:4]
    assert abs(m[0]) < 1e-9 and abs(m[1]) > 0.5


# --- PX4's attitude and rate loops on the nonlinear plant ------------------------------------

def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


class Px4AttitudeLoops:
    """PX4's AttitudeControl (yaw weight 1: the full quaternion error, eq = 2 imag(q^-1 qd)
    with qw >= 0, times MC_*_P, limited to MC_*RATE_MAX) and RateControl (K (P e + I int e),
    the integrator scaled down for errors near 400 deg/s and limited to MC_*_INT_LIM)."""

    def __init__(self, p: dict[str, float]) -> None:
        rate = ("ROLLRATE", "PITCHRATE", "YAWRATE")
        self.att_p = np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]])
        self.rate_max = np.radians([p[f"MC_{r}_MAX"] for r in rate])
        k = np.array([p[f"MC_{r}_K"] for r in rate])
        self.kp = k * np.array([p[f"MC_{r}_P"] for r in rate])
        self.ki = k * np.array([p[f"MC_{r}_I"] for r in rate])
        self.kd = k * np.array([p[f"MC_{r}_D"] for r in rate])
        self.lim = np.array([p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]])
        self.integral = np.zeros(3)
        self.last_rate = np.zeros(3)

    def torque(self, q, q_sp, rates, dt):
        qe = _qmul(np.r_[q[0], -q[1:]], q_sp)
        eq = 2.0 * np.sign(qe[0] or 1.0) * qe[1:]
        rate_sp = np.clip(eq * self.att_p, -self.rate_max, self.rate_max)
        err = rate_sp - rates
        accel = (rates - self.last_rate) / dt
        self.last_rate = rates.copy()
        out = self.kp * err + self.integral - self.kd * accel
        i_factor = np.maximum(0.0, 1.0 - (err / np.radians(400.0)) ** 2)
        self.integral = np.clip(self.integral + i_factor * self.ki * err * dt, -self.lim, self.lim)
        return out


def test_px4_loops_hold_the_nonlinear_plant_level(paper_params):
    """PX4's loops with the files' gains and allocation, at PX4 SITL's 250 Hz, bring the
    nonlinear saucer back from a 6 deg roll, -4 deg pitch and 15 deg yaw error at hover thrust."""
    from plant.frames import euler_to_quat, quat_to_euler
    from plant.sim import Simulator
    from plant.trim import trim

    p = _load(PARAMS_FILE)
    tr = trim(paper_params, altitude=30.0)
    x0 = tr.x.copy()
    x0[6:10] = euler_to_quat(np.radians(6.0), np.radians(-4.0), np.radians(15.0))
    sim = Simulator(paper_params, x0)
    loops = Px4AttitudeLoops(p)
    alloc = Px4Allocator(p)
    q_sp = euler_to_quat(0.0, 0.0, 0.0)
    thrust = -p["MPC_THR_HOVER"]
    dt = 0.004
    peak_rate = 0.0
    for _ in range(int(10.0 / dt)):
        x = sim.x
        tau = loops.torque(x[6:10], q_sp, x[10:13].copy(), dt)
        u = alloc.controls(np.r_[tau, 0.0, 0.0, thrust])[:4]
        sim.step(u, 4)
        peak_rate = max(peak_rate, float(np.max(np.abs(sim.x[10:12]))))
    roll, pitch, yaw = np.degrees(quat_to_euler(sim.x[6:10]))
    assert abs(roll) < 0.3 and abs(pitch) < 0.3 and abs(yaw) < 0.5
    assert np.max(np.abs(sim.x[10:13])) < np.radians(0.2)
    # the roll/pitch rate limit holds (with the overshoot of a 8 rad/s loop)
    assert peak_rate < 1.3 * np.radians(p["MC_ROLLRATE_MAX"])


def test_docs_quote_the_files():
    """docs/px4.md explains the values: its figures are the files' (regenerated files whose
    values moved need the page updated too)."""
    doc = (ROOT / "docs" / "px4.md").read_text()
    p = _load(PARAMS_FILE)
    for name in ("CA_SV_CS0_TRQ_R", "CA_SV_CS1_TRQ_P", "CA_SV_CS2_TRQ_Y", "THR_MDL_FAC",
                 "MPC_THR_HOVER", "MPC_THR_MAX", "MPC_THR_MIN", "MC_PITCHRATE_MAX",
                 "MC_YAWRATE_MAX", "MPC_XY_VEL_MAX", "MPC_XY_CRUISE", "MPC_ACC_HOR",
                 "MPC_TILTMAX_AIR", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_D_ACC"):
        m = re.search(rf"`{name}`\s+(-?\d+(?:\.\d+)?)", doc)
        assert m, f"docs/px4.md does not quote {name}"
        assert float(m.group(1)) == pytest.approx(p[name], abs=1e-9), name
    assert f"{_torque_unit():.3f} N m" in doc
    for axis, rate, att in (("roll", "ROLLRATE", "ROLL"), ("pitch", "PITCHRATE", "PITCH"),
                            ("yaw", "YAWRATE", "YAW")):
        row = re.search(rf"^  \| {axis} \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|",
                        doc, re.M)
        assert row, f"no gain row for {axis}"
        got = [float(g) for g in row.groups()]
        want = [p[f"MC_{att}_P"], p[f"MC_{rate}_K"], p[f"MC_{rate}_P"], p[f"MC_{rate}_I"]]
        assert got == pytest.approx(want, abs=1e-9), axis


def test_the_calm_scenario_loads():
    from plant.scenario import load_scenario

    sc = load_scenario(PX4_DIR / "calm.toml")
    assert sc.initial_state == "ground" and not sc.wind and not sc.perturbation


@pytest.mark.parametrize("path", [PARAMS_FILE, SITL_FILE], ids=lambda p: p.name)
def test_px4s_own_constraints_hold(path):
    """MulticopterPositionControl::parameters_update constrains (and warns about) a cruise speed
    above the maximum, a hover thrust outside min/max, take-off and landing speeds above the
    vertical limits and automatic climb/descent rates above them: none of it may trigger."""
    p = _load(path)
    assert p["MPC_XY_CRUISE"] <= p["MPC_XY_VEL_MAX"]
    assert p["MPC_THR_MIN"] < p["MPC_THR_HOVER"] < p["MPC_THR_MAX"]
    assert p["MPC_TKO_SPEED"] <= p["MPC_Z_VEL_MAX_UP"]
    assert p["MPC_LAND_SPEED"] <= p["MPC_Z_VEL_MAX_DN"]
    assert p["MPC_Z_V_AUTO_UP"] <= p["MPC_Z_VEL_MAX_UP"]
    assert p["MPC_Z_V_AUTO_DN"] <= p["MPC_Z_VEL_MAX_DN"]
