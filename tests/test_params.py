"""The vehicle's parameter file: sources and units present, bad values rejected naming the key;
the flight computer's parameter registry: PX4's types (INT32, enumerations) and their wire
encoding."""

import math
import tomllib

import pytest

from plant.params import SCHEMA, ParameterError, default_params_path, load_params, parse_params


def _doc():
    return tomllib.loads(default_params_path().read_text())


def test_paper_vehicle_loads_with_a_source_for_every_value():
    p = load_params()
    assert p.mass == 10.0
    assert p["vehicle.duct_outer_diameter"] == 1.5
    assert p["vehicle.height"] == 0.5
    assert p["rotor.n_blades"] == 4
    assert len(p.sources) == len(SCHEMA)
    assert all(s.strip() for s in p.sources.values())
    assert 1.1 < p.rho < 1.23  # ISA at the home altitude


@pytest.mark.parametrize("mutation, match", [
    (lambda d: d["vehicle"].pop("mass"), "vehicle.mass"),
    (lambda d: d["rotor"]["radius"].update(value=math.nan), "rotor.radius"),
    (lambda d: d["rotor"]["radius"].update(value=math.inf), "rotor.radius"),
    (lambda d: d["vanes"]["max_deflection"].update(value=-1.0), "vanes.max_deflection"),
    (lambda d: d["vehicle"]["Ixx"].update(unit="g*cm^2"), "vehicle.Ixx"),
    (lambda d: d["vehicle"].update(colour={"value": 1, "unit": "1", "source": "x"}),
     "vehicle.colour"),
    (lambda d: d["rotor"]["n_blades"].update(value=3.5), "rotor.n_blades"),
    (lambda d: d["rotor"]["chord"].update(value="wide"), "rotor.chord"),
    (lambda d: d["vehicle"]["Izz"].update(value=5.0), "inertia"),
])
def test_bad_file_is_rejected_naming_the_key(mutation, match):
    doc = _doc()
    mutation(doc)
    with pytest.raises(ParameterError, match=match.replace(".", r"\.")):
        parse_params(doc)


def test_malformed_toml_names_the_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[vehicle\nmass = 3")
    with pytest.raises(ParameterError, match="bad.toml"):
        load_params(f)


def test_perturbation_scales_inertia_and_rejects_nonsense():
    p = load_params()
    q = p.perturbed(inertia=1.2)
    assert q["vehicle.Ixx"] == pytest.approx(1.2 * p["vehicle.Ixx"])
    assert q["vehicle.Izz"] == pytest.approx(1.2 * p["vehicle.Izz"])
    assert q.mass == p.mass
    with pytest.raises(ParameterError, match="positive"):
        p.perturbed(mass=-1.0)
    with pytest.raises(ParameterError, match="unknown perturbation"):
        p.perturbed(wingspan=1.1)


# ----------------------------------------------------------------------------- the registry
# (controller/params.py: the flight computer's parameters, typed as PX4's; served over MAVLink by
# hil/autopilot/params.py)


def test_int32_parameters_take_integers_in_range_and_enumerations_their_values():
    from controller.params import INT32, ParamRegistry, Tunable

    reg = ParamRegistry()
    changes = []
    reg.register(Tunable("T_COUNT", 3, 0, 10, "a count", INT32), lambda n, v: changes.append(v))
    reg.register(Tunable("T_ACTION", 2, 1, 6, "an action", INT32, ((1, "a"), (2, "b"), (6, "c"))))
    assert reg.get("T_COUNT") == 3 and type(reg.get("T_COUNT")) is int
    assert reg.set("T_COUNT", 7.0) is None and changes == [7] and type(changes[0]) is int
    assert reg.set("T_COUNT", 7.5) == "T_COUNT: 7.5 not an integer (INT32)"
    assert reg.set("T_COUNT", 11) == "T_COUNT: 11 outside [0, 10]"
    assert "not finite" in reg.set("T_COUNT", math.nan)
    assert reg.set("T_ACTION", 4) == "T_ACTION: 4 not one of 1, 2, 6"
    assert reg.set("T_ACTION", 6) is None and reg.get("T_ACTION") == 6
    assert reg.get("T_COUNT") == 7 and changes == [7]


@pytest.mark.parametrize("args, match", [
    (("T_X", 1.5, 0, 3, "", "INT32"), "not an int32"),
    (("T_X", 1, 0, 2**31, "", "INT32"), "not an int32"),
    (("T_X", 1, 0, 3, "", "INT64"), "neither REAL32 nor INT32"),
    (("T_X", 1, 0, 3, "", "INT32", ((0, "a"), (2, "b"))), "enumeration"),
    (("T_X", 1, 0, 3, "", "INT32", ((1, "a"), (5, "b"))), "enumeration"),
    (("T_X", 1.0, 0.0, 3.0, "", "REAL32", ((1, "a"),)), "only an INT32"),
    (("T_X", 5.0, 0.0, 3.0), "outside range"),
])  # fmt: skip
def test_bad_parameter_definitions_are_refused(args, match):
    from controller.params import Tunable

    with pytest.raises(ValueError, match=match):
        Tunable(*args)


def test_int32_wire_encoding_is_the_int32s_bytes_as_px4_sends_them():
    """PX4 (mavlink_parameters.cpp) memcpy's an int32 into PARAM_VALUE's float field."""
    import struct

    from hil.autopilot.params import decode_value, encode_value
    from hil.wire import mavlink2 as M

    for v in (0, 1, 5, 10, 300, -1, 2**31 - 1, -(2**31)):
        raw = encode_value("INT32", v)
        assert struct.pack("<f", raw) == struct.pack("<i", v)
        assert decode_value(M.MAV_PARAM_TYPE_INT32, raw) == v
        msg = M.MAVLink_param_value_message(b"X", raw, M.MAV_PARAM_TYPE_INT32, 1, 0)
        back = M.MAVLink(None).decode(bytearray(msg.pack(M.MAVLink(None, 1, 1))))
        assert decode_value(back.param_type, back.param_value) == v  # survives the wire
    assert encode_value("REAL32", 2.5) == 2.5 == decode_value(M.MAV_PARAM_TYPE_REAL32, 2.5)
    assert encode_value("INT32", 10) != 10.0  # not ArduPilot's cast
