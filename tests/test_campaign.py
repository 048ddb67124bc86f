"""Monte Carlo campaign: sampling, the batched engine against the single-flight path, outputs,
the Dask path and the campaign file checks."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest

from apps.campaign_cli import campaign_main
from controller.design import make_law
from plant.params import load_params
from plant.scenario import load_scenario, parse_scenario
from sim import campaign as cp
from sim.offline import fly

PARAMS = load_params()


def small_campaign(**over) -> cp.Campaign:
    """8 flights of 10 s over the default box, the gust early enough to settle after it."""
    c = cp.load_campaign("default")
    box = {**c.box, "gust_time_s": (4.0, 6.0), "initial_roll_deg": (-2.0, 2.0),
           "initial_pitch_deg": (-2.0, 2.0)}
    return c.with_(**{"flights": 8, "duration": 10.0, "chunk": 4, "box": box, "worst": 2,
                      **over})


@pytest.fixture(scope="module")
def gains(paper_gains):
    return paper_gains


@pytest.fixture(scope="module")
def small_run(gains, tmp_path_factory):
    """The small campaign through the CLI, in process: (campaign, output folder)."""
    doc, path = gains
    c = small_campaign()
    out = tmp_path_factory.mktemp("campaign")
    src = out / "small.toml"
    src.write_text(_campaign_toml(c))
    rc = campaign_main([str(src), "--gains", str(path), "--out", str(out / "run"),
                           "--no-progress"])
    assert rc == 0
    return cp.load_campaign(src), out / "run"


def _campaign_toml(c: cp.Campaign) -> str:
    top = {k: getattr(c, k) for k in ("name", "description", "flights", "sampling", "seed",
                                       "duration", "chunk", "mode", "altitude", "yaw_deg",
                                       "worst")}
    top["designs"] = list(c.designs)
    lines = ["[campaign]"] + [f"{k} = {cp._toml_value(v)}" for k, v in top.items()]
    lines += ["[box]"] + [f"{k} = {cp._toml_value(list(v))}" for k, v in c.box.items()]
    if c.noise is not None:
        lines += ["[noise]", "enabled = true"] + [f"{k} = {v!r}" for k, v in c.noise.items()]
    lines += ["[criteria]"] + [f"{k} = {v!r}" for k, v in c.criteria.items()]
    return "\n".join(lines) + "\n"


def test_default_campaign_file_is_valid_and_declares_the_issue_box():
    c = cp.load_campaign("default")
    assert c.flights == 1000 and c.duration == 60.0 and c.sampling == "lhs"
    assert c.box["inertia"] == (0.8, 1.2) and c.box["mass"] == (0.9, 1.1)
    assert {"h2hinf", "pid"} <= set(c.designs)
    assert c.noise is not None and set(c.criteria) == set(cp.CRITERIA)


def test_lhs_samples_cover_the_box_one_per_stratum():
    c = cp.load_campaign("default").with_(flights=64)
    rows = cp.sample_flights(c)
    for k, (lo, hi) in c.box.items():
        v = np.array([r[k] for r in rows])
        assert v.min() >= lo and v.max() <= hi, k
        if hi > lo:
            strata = np.floor((v - lo) / (hi - lo) * len(rows)).astype(int)
            assert sorted(strata) == list(range(len(rows))), k
    # seeded: the same campaign samples the same flights, another seed others
    assert cp.sample_flights(c) == rows
    assert cp.sample_flights(c.with_(seed=c.seed + 1)) != rows
    rnd = cp.sample_flights(c.with_(sampling="random"))
    assert rnd != rows and all(lo <= r["mass"] <= hi for r in rnd for lo, hi in [c.box["mass"]])


def test_flight_scenario_equals_its_file_read_back():
    c = small_campaign()
    for row in cp.sample_flights(c):
        text = cp.scenario_toml(cp.scenario_doc(c, row), "a header\nof two lines")
        back = parse_scenario(tomllib.loads(text))
        assert back.with_(source_file="") == cp.flight_scenario(c, row).with_(source_file="")


def test_batched_wind_equals_each_flights_wind_object_bit_for_bit():
    c = small_campaign(flights=3, box={**small_campaign().box, "dryden_w20_mps": (0.5, 8.0)})
    scen = [cp.flight_scenario(c, r) for r in cp.sample_flights(c)]
    from plant.wind import BatchWind

    bw = BatchWind([s.make_wind() for s in scen], 1e-3)
    m = 4500  # past a refill of the Dryden noise block (4096 steps)
    got = np.concatenate([bw.block(1000), bw.block(m - 1000)])
    for i, s in enumerate(scen):
        w = s.make_wind()
        ref = np.array([w.velocity(k * 1e-3, np.zeros(3)) for k in range(m)])
        assert np.array_equal(got[:, i], ref), i


def test_batched_truth_velocity_and_noise_equal_the_single_path():
    from controller.law import Estimate
    from plant.truth_noise import TruthNoise
    from plant.vehicle import vel_ned_batch

    rng = np.random.default_rng(5)
    x = rng.normal(size=(50, 17))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1)[:, None]
    v = vel_ned_batch(x)
    for i in range(len(x)):
        assert np.array_equal(v[i], Estimate.from_state(0.0, x[i]).vel_ned)
    levels = {"pos_m": 0.1, "vel_mps": 0.2, "att_deg": 0.3, "rate_dps": 0.4}
    batch = TruthNoise(list(range(50)), **levels)
    for _ in range(3):
        out = batch.apply(x[:, 0:3], v, x[:, 6:10], x[:, 10:13])
    for i in (0, 17, 49):
        one = TruthNoise([i], **levels)
        for _ in range(3):
            ref = one.apply(x[i:i + 1, 0:3], v[i:i + 1], x[i:i + 1, 6:10], x[i:i + 1, 10:13])
        for a, b in zip(out, ref, strict=True):
            assert np.array_equal(a[i], b[0])


def test_small_campaign_writes_its_files(small_run):
    c, out = small_run
    rows = cp.read_table(out / "flights.csv")
    assert len(rows) == c.flights * len(c.designs)
    assert [r["design"] for r in rows] == [d for d in c.designs for _ in range(c.flights)]
    assert set(cp.CSV_COLUMNS) == set(rows[0])
    s = json.loads((out / "summary.json").read_text())
    # flown on the flight computers' estimators, as the table and the summary say
    assert c.estimate == s["campaign"]["estimate"] == "estimator"
    assert {r["estimate"] for r in rows} == {"estimator"}
    for d in c.designs:
        ds = s["designs"][d]
        assert ds["flights"] == c.flights and 0.0 <= ds["pass_rate"] <= 1.0
        assert len(ds["worst"]) == c.worst
        assert ds["passed"] == sum(r["passed"] == "true" for r in rows if r["design"] == d)
    assert s["speed"]["flights"] == c.flights * len(c.designs) and s["speed"]["wall_s"] > 0
    assert (out / "envelope.png").stat().st_size > 10_000
    env = np.load(out / "envelope.npz")
    assert env["h2hinf"].shape == (c.flights, int(c.duration * 25), 3)
    assert (out / "worst.toml").exists()
    assert len(list((out / "worst").glob("*.toml"))) == c.worst * len(c.designs)
    # the H2/H-infinity design meets the criteria on this mild box
    h = [r for r in rows if r["design"] == "h2hinf"]
    assert all(r["diverged"] == "false" for r in h)


def test_worst_case_rerun_alone_reproduces_its_figures_exactly(small_run, gains, tmp_path):
    from apps.sim_cli import main as sim_main

    c, out = small_run
    s = json.loads((out / "summary.json").read_text())
    table = {(r["design"], int(r["flight"])): r for r in cp.read_table(out / "flights.csv")}
    for d in c.designs:
        w = s["designs"][d]["worst"][0]
        # through hil-sim, as the file's header says
        rc = sim_main(["--scenario", w["file"], "--gains", s["designs"][d]["gains_file"],
                       "--controllers", cp.DESIGNS[d][0], "--no-envelope", "--no-progress",
                       "--out", str(tmp_path / d), "--catalogue", "off"])
        assert rc == 0
        alone = json.loads((tmp_path / d / "summary.json").read_text())
        fig = alone["controllers"][cp.DESIGNS[d][0]]
        row = table[(d, w["flight"])]
        for k in cp.FIGURE_COLUMNS:
            assert cp._csv_value(fig[k]) == row[k], (d, k)
            assert fig[k] == w["figures"][k] or (fig[k] is None and w["figures"][k] is None)
    # and worst.toml is a scenario hil-sim reads
    assert load_scenario(out / "worst.toml").duration == c.duration


def test_worst_case_rerun_with_strong_turbulence_and_a_divergence(gains):
    """The exactness holds where it is hardest: strong Dryden turbulence (the wind changes at
    every physics step) and a PID flight that diverges mid-record."""
    doc, _ = gains
    c = small_campaign(flights=2, designs=("h2hinf", "pid"), estimate="truth-noise",
                       box={**small_campaign().box, "dryden_w20_mps": (6.0, 8.0),
                            "gust_time_s": (4.0, 5.0), "gust_strength_mps": (5.0, 6.0),
                            "initial_roll_deg": (4.5, 5.0), "initial_pitch_deg": (4.5, 5.0),
                            "inertia": (0.8, 0.85)})
    rows = cp.sample_flights(c)
    res = cp.run_chunk(c, PARAMS, {"h2hinf": doc, "pid": doc}, rows)
    assert any(row["diverged"] for row in res.rows["pid"])
    for d, r in [("pid", rows[0]), ("pid", rows[1]), ("h2hinf", rows[0])]:
        alone = fly(cp.flight_scenario(c, r), PARAMS,
                    make_law(doc, cp.DESIGNS[d][0], PARAMS["environment.gravity"])).summary
        assert {k: alone[k] for k in cp.FIGURE_COLUMNS} == {
            k: res.rows[d][r["flight"]][k] for k in cp.FIGURE_COLUMNS}


def test_dask_local_cluster_gives_the_same_table(small_run, gains, tmp_path):
    doc, path = gains
    c, out = small_run
    rc = campaign_main([c.source_file, "--gains", str(path), "--out", str(tmp_path / "dask"),
                           "--dask", "--no-progress", "--no-plots"])
    assert rc == 0
    assert (tmp_path / "dask" / "flights.csv").read_bytes() == (out / "flights.csv").read_bytes()
    s = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert s["speed"]["executor"].startswith("dask local")


@pytest.mark.parametrize("change, key", [
    ({"campaign": {"colour": 1}}, "campaign.colour"),
    ({"box": {"inertia": [1.2, 0.8]}}, "box.inertia"),
    ({"box": {"wind": [0, 1]}}, "box.wind"),
    ({"box": {"mass": 1.0}}, "box.mass"),
    ({"campaign": {"sampling": "sobol"}}, "campaign.sampling"),
    ({"campaign": {"designs": ["h2hinf", "lqr"]}}, "campaign.designs"),
    ({"campaign": {"flights": 0}}, "campaign.flights"),
    ({"campaign": {"estimate": "gps"}}, "campaign.estimate"),
    ({"campaign": {"duration": math.nan}}, "campaign.duration"),
    ({"criteria": {"max_roll": 3.0}}, "criteria.max_roll"),
    ({"noise": {"att_deg": -1.0}}, "noise.att_deg"),
    ({"box": {"gust_time_s": [50.0, 70.0]}}, "box.gust_time_s"),
    ({"extra": {}}, "extra"),
])
def test_bad_campaign_file_is_rejected_naming_the_key(tmp_path, change, key):
    doc = tomllib.loads((cp.CAMPAIGN_DIR / "default.toml").read_text())
    for sec, table in change.items():
        doc.setdefault(sec, {}).update(table)
    with pytest.raises(cp.CampaignError, match=key.replace(".", r"\.")):
        cp.parse_campaign(doc)
    # and through the CLI: exit status 2 naming the key
    bad = tmp_path / "bad.toml"
    bad.write_text("[campaign]\nname = 'x'\nflights = 2\ncolour = 'red'\n")
    assert campaign_main([str(bad), "--out", str(tmp_path / "o")]) == 2
