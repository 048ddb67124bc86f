"""The offline closed loop: the paper scenario on the nonlinear plant, and hil-sim's files."""

import json

import numpy as np
import pytest

from controller.design import make_law
from plant.params import load_params
from plant.scenario import ScenarioError, load_scenario, parse_scenario
from sim.offline import fly

PARAMS = load_params()


@pytest.fixture
def gains(paper_gains):
    return paper_gains


def test_paper_scenario_h2hinf_recovers_and_beats_pid(gains):
    """The paper's comparison, on ground truth (docs/control.md's first table)."""
    doc, _ = gains
    sc = load_scenario("paper")
    h = fly(sc, PARAMS, make_law(doc, "h2hinf"), estimate="truth").summary
    p = fly(sc, PARAMS, make_law(doc, "pid"), estimate="truth").summary
    assert h["estimate"] == p["estimate"] == "truth"
    assert not h["diverged"]
    assert h["settling_time_s"] is not None and h["settling_time_s"] < 5.0
    assert not h["saturated"]
    assert h["max_position_error_m"] < 2.0
    # the attitude loop's own figure: peak attitude error to its setpoint after the gust (the
    # raw pitch peak is dominated by the lean into the wind that the position loop commands)
    err_h = max(h[f"peak_{a}_tracking_error_deg"] for a in ("roll", "pitch", "yaw"))
    err_p = max(p[f"peak_{a}_tracking_error_deg"] for a in ("roll", "pitch", "yaw"))
    assert err_h < err_p
    assert h["peak_roll_dev_deg"] < p["peak_roll_dev_deg"]
    assert h["settling_time_s"] < p["settling_time_s"]


def test_paper_scenario_on_the_estimator_by_default(gains):
    """The paper scenario flies the flight computer's estimator unless told otherwise, and
    recovers from the gust on it (docs/control.md's estimator columns)."""
    doc, _ = gains
    s = fly(load_scenario("paper"), PARAMS, make_law(doc, "h2hinf")).summary
    assert s["estimate"] == "estimator"
    assert not s["diverged"] and not s["saturated"]
    assert s["settling_time_s"] is not None and s["settling_time_s"] < 5.0
    assert s["max_position_error_m"] < 2.0


def test_attitude_mode_returns_to_level_like_the_paper(gains):
    doc, _ = gains
    sc = load_scenario("paper").with_(mode="attitude", duration=30.0)
    rec = fly(sc, PARAMS, make_law(doc, "h2hinf"))
    s = rec.summary
    assert not s["diverged"]
    # no position hold: the vehicle drifts with the wind and its attitude returns to level
    assert abs(s["final_roll_deg"]) < 1.0 and abs(s["final_pitch_deg"]) < 1.0
    assert rec.column("pn")[-1] > 1.0  # it drifted north with the gust


def test_takeoff_from_ground_and_land(gains):
    doc, _ = gains
    sc = load_scenario("takeoff")
    rec = fly(sc, PARAMS, make_law(doc, "h2hinf"))
    alt = -rec.column("pd")
    t = rec.column("t")
    assert alt[0] < 0.3
    assert np.max(alt[(t > 10) & (t < 30)]) == pytest.approx(3.0, abs=0.3)
    assert alt[-1] < 0.3  # back on the ground
    assert rec.column("throttle")[-1] == 0.0  # and idle


def test_hil_sim_writes_its_files(tmp_path, gains):
    from apps.sim_cli import main

    _, path = gains
    out = tmp_path / "run"
    rc = main(["--scenario", "paper", "--gains", str(path), "--out", str(out),
               "--no-envelope", "--no-progress"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["controllers"]) == {"h2hinf", "pid"}
    assert {c["estimate"] for c in s["controllers"].values()} == {"estimator"}  # the default
    assert (out / "attitude.png").stat().st_size > 10_000
    tab = np.loadtxt(out / "timeseries_h2hinf.csv", delimiter=",", skiprows=1)
    assert tab.shape[0] == 10_000 and tab.shape[1] == 24


def test_wrong_scenario_is_rejected_naming_the_key(tmp_path):
    with pytest.raises(ScenarioError, match="initial.colour"):
        parse_scenario({"scenario": {"name": "x", "duration": 1.0}, "initial": {"colour": 1}})
    with pytest.raises(ScenarioError, match="scenario.duration"):
        parse_scenario({"scenario": {"name": "x", "duration": float("nan")}})
    with pytest.raises(ScenarioError, match="wind"):
        parse_scenario({"scenario": {"name": "x", "duration": 1.0},
                        "wind": [{"type": "tornado"}]})
    from apps.sim_cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nname = "b"\nduration = 5.0\n[control]\nmode = "loop"\n')
    assert main(["--scenario", str(bad), "--no-progress"]) == 2
