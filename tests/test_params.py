"""The parameter file: sources and units present, bad values rejected naming the key."""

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
