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
    doc, _ = gains
    sc = load_scenario("paper")
    h = fly(sc, PARAMS, make_law(doc, "h2hinf")).summary
    p = fly(sc, PARAMS, make_law(doc, "pid")).summary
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


def test_law_single_and_batch_paths_agree_bit_for_bit(gains):
    """FlightControlLaw.update (one vehicle) and update_batch (N) run one kernel: the same
    commands, saturation flags and setpoints, bit for bit, whatever the input arrays' type."""
    from controller.law import Estimate, Target

    doc, _ = gains
    single = [make_law(doc, "h2hinf") for _ in range(3)]
    batch = make_law(doc, "h2hinf")
    rng = np.random.default_rng(11)
    n = len(single)
    for k in range(400):
        pos = rng.normal(size=(n, 3)) * 2.0 - [0.0, 0.0, 2.0]
        vel32 = rng.normal(size=(n, 3)).astype(np.float32)
        vel, rates = vel32.astype(float), rng.normal(size=(n, 3)) * (5.0 if k % 40 else 50.0)
        quat = rng.normal(size=(n, 4)) * [1.0, 0.2, 0.2, 0.5]
        quat /= np.linalg.norm(quat, axis=1)[:, None]
        hold, yaw = rng.normal(size=3) * 4.0, float(rng.normal())
        mode = "attitude" if k % 9 == 0 else "fly"
        u, sat, sp = batch.update_batch(pos, vel, quat, rates, hold, yaw, mode, 1.5, 0.7, 2.0)
        for i, law in enumerate(single):
            # float32 and strided inputs are read as float64, as the batch's are
            est = Estimate(0.0, pos[i], vel32[i],
                           np.asfortranarray(np.tile(quat[i], (2, 1)))[0], list(rates[i]))
            c = law.update(est, Target(hold, yaw, mode, 1.5, 0.7, 2.0))
            assert (c.throttle, c.roll, c.pitch, c.yaw) == tuple(u[i])
            assert c.saturated == tuple(bool(b) for b in sat[i])
            assert c.attitude_setpoint == tuple(sp[i])


def test_hil_fc_law_path_reads_any_float_vectors_as_float64(gains):
    """hil-fc's path (TupleLawAdapter.update, arrays straight into the kernel) gives, for float32
    or integer vectors, what their float64 copies give."""
    from controller.law import TupleLawAdapter
    from controller.modes import Target
    from hil.autopilot.autopilot import Estimate

    doc, _ = gains
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.int64):
        a, b = TupleLawAdapter(make_law(doc, "h2hinf")), TupleLawAdapter(make_law(doc, "h2hinf"))
        for _ in range(100):
            q = rng.normal(size=4) * [1.0, 0.1, 0.1, 0.5]
            arrays = [(rng.normal(size=3) * 3.0 - [0.0, 0.0, 3.0]).astype(dtype),
                      (rng.normal(size=3) * 3.0).astype(dtype),
                      (q / np.linalg.norm(q) * (1 if dtype is np.float32 else 2)).astype(dtype),
                      (rng.normal(size=3) * 2.0).astype(dtype)]
            target = Target(rng.normal(size=3) - [0.0, 0.0, 3.0], 0.3, 1.5, 0.7)
            assert (a.update(0.0, Estimate(0.0, *arrays), target)
                    == b.update(0.0, Estimate(0.0, *(x.astype(float) for x in arrays)), target))
