"""The run catalogue (SQLite) and the export of run time series (.mat, tidy CSV)."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import sqlite3

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"

from ground_station import catalogue as cat  # noqa: E402
from ground_station import cli as gcs_cli  # noqa: E402

COLUMNS = ("t", "roll_deg", "pitch_deg", "yaw_deg", "throttle")
UNITS = ("s", "deg", "deg", "deg", "1")


def _figures(peak: float, settling: float | None) -> dict:
    return {"peak_roll_dev_deg": peak, "peak_pitch_dev_deg": peak / 2, "peak_yaw_dev_deg": 0.1,
            "settling_time_s": settling, "diverged": False, "saturated": False}


def make_sim_folder(path, peaks=(2.5, 4.0)):
    """A hil-sim run folder: summary.json and timeseries_<controller>.csv for h2hinf and pid."""
    path.mkdir(parents=True, exist_ok=True)
    t = np.arange(0, 2.0, 0.01)
    summary = {"scenario": "paper", "description": "test", "controllers": {}}
    for k, (name, peak) in enumerate(zip(("h2hinf", "pid"), peaks, strict=True)):
        data = np.column_stack([t, peak * np.sin(t + k), np.cos(t), 0.1 * t, 0.5 + 0 * t])
        header = ",".join(f"{c} [{u}]" for c, u in zip(COLUMNS, UNITS, strict=True))
        np.savetxt(path / f"timeseries_{name}.csv", data, delimiter=",", header=header,
                   comments="", fmt="%.6g")
        summary["controllers"][name] = _figures(peak, 3.0 + k)
    (path / "summary.json").write_text(json.dumps(summary))
    return path


def make_hil_folder(path, n=100):
    """A HIL run folder: flight.tlog with ATTITUDE at 50 Hz and HIL_ACTUATOR_CONTROLS."""
    from ground_station.tlog import TlogWriter, mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path.mkdir(parents=True, exist_ok=True)
    t0 = 1_700_000_000_000_000
    with TlogWriter(path / "flight.tlog") as log:
        for i in range(n):
            boot_ms = 20 * i
            roll = math.radians(3.0) * math.sin(i / 10)
            att = mavlink2.MAVLink_attitude_message(boot_ms, roll, 0.01, 0.5, 0, 0, 0)
            log.write(att.pack(mav), t0 + boot_ms * 1000)
            if i % 2 == 0:
                act = mavlink2.MAVLink_hil_actuator_controls_message(
                    boot_ms * 1000, [0.6, 0.1, -0.1, 0.0] + [0.0] * 12, 0, 1)
                log.write(act.pack(mav), t0 + boot_ms * 1000 + 1)
    hil_figures = {"source": str(path / "flight.tlog"), "time_base": "boot",
                   "attitude": _figures(3.0, None), "max_altitude_m": 3.1}
    (path / "summary.json").write_text(json.dumps(hil_figures))
    return path


@pytest.fixture
def db(tmp_path, monkeypatch):
    path = tmp_path / "cat" / "catalogue.sqlite"
    monkeypatch.setenv(cat.CATALOGUE_ENV, str(path))
    return path


def test_record_list_show_compare(tmp_path, db, capsys):
    sim = make_sim_folder(tmp_path / "sim")
    hil = make_hil_folder(tmp_path / "hil")
    params = tmp_path / "saucer.toml"
    params.write_text("mass = 1.0\n")
    sim_id = cat.record_run("hil-sim", sim, params_file=params, command=["hil-sim", "--x"])
    hil_id = cat.record_run("hil", hil, controller="h2hinf", params_file=params)
    assert sim_id != hil_id and len(sim_id.split("-")) == 3

    runs = cat.list_runs()
    assert [r.id for r in runs] == [hil_id, sim_id]  # newest first
    sim_run = cat.get_run(sim_id)
    if not hil_id.startswith(sim_id[:-1]):
        assert cat.get_run(sim_id[:-1]).id == sim_id  # a unique prefix will do
    with pytest.raises(cat.CatalogueError, match="ambiguous"):
        cat.get_run("2")
    assert sim_run.scenario == "paper" and sim_run.controller == "h2hinf,pid"
    assert sim_run.params_sha256 == cat.file_sha256(params)
    assert sim_run.command == "hil-sim --x"
    assert sim_run.peak_attitude_dev_deg == pytest.approx(4.0)  # worst of its controllers
    assert sim_run.settling_time_s == pytest.approx(4.0) and sim_run.passed is True
    hil_run = cat.get_run(hil_id)
    assert hil_run.peak_attitude_dev_deg == pytest.approx(3.0) and hil_run.passed is False
    assert cat.get_run("latest").id == hil_id
    assert [r.id for r in cat.list_runs(kind="hil-sim")] == [sim_id]
    assert [r.id for r in cat.list_runs(controller="pid")] == [sim_id]

    table = cat.compare_runs([f"{sim_id}:h2hinf", hil_id])
    assert table.columns == [f"{sim_id}:h2hinf", hil_id]
    assert table.value("peak_roll_dev_deg", 0) == pytest.approx(2.5)
    assert table.value("peak_roll_dev_deg", 1) == pytest.approx(3.0)
    assert table.value("max_altitude_m", 1) == pytest.approx(3.1)
    assert len(cat.compare_runs([sim_id]).columns) == 2  # both controllers

    assert _run_cli(["runs", "list"]) == 0
    out = capsys.readouterr().out
    assert f"{sim_id}:pid" in out and hil_id in out and "paper" in out
    assert _run_cli(["runs", "show", hil_id]) == 0
    out = capsys.readouterr().out
    assert "max_altitude_m" in out and hil_run.params_sha256 in out
    png = tmp_path / "cmp.png"
    assert _run_cli(["runs", "compare", f"{sim_id}:h2hinf", f"{sim_id}:pid", hil_id,
                     "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "peak_roll_dev_deg" in out and "2.5" in out and "4" in out and "3" in out
    assert png.stat().st_size > 10_000
    assert _run_cli(["runs", "show", "nonexistent"]) == 2
    assert "nonexistent" in capsys.readouterr().err


def _registered() -> bool:
    """Whether ``hil-gcs`` has the ``runs`` and ``export`` subcommands yet."""
    try:
        parser = gcs_cli.build_parser()
        parser.parse_args(["runs", "list"])
        parser.parse_args(["export", "x", "--mat"])
    except SystemExit:
        return False
    return True


def _run_cli(argv: list[str]) -> int:
    """Through ``hil-gcs`` once the lead has wired it in, else a parser built from add_cli."""
    if _registered():
        return gcs_cli.main(argv)
    import argparse

    parser = argparse.ArgumentParser(prog="hil-gcs")
    sub = parser.add_subparsers(dest="command", required=True)
    cat.add_cli(sub)
    from ground_station import export_cli

    export_cli.add_cli(sub)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


def _writer(path: str, n: int, tag: str, barrier) -> None:
    barrier.wait(timeout=30)  # both start together, on a catalogue that does not exist yet
    for i in range(n):
        cat.record_run("campaign", f"/tmp/{tag}-{i}", figures=_figures(1.0 + i, 2.0),
                       controller="h2hinf", command=[tag, str(i)], catalogue=path)


def test_two_writers_at_once(tmp_path):
    path = str(tmp_path / "catalogue.sqlite")
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_writer, args=(path, 50, tag, barrier)) for tag in ("a", "b")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0, 0]
    assert cat.count_runs(catalogue=path) == 100
    assert cat.check_catalogue(catalogue=path) == ["ok"]
    runs = cat.list_runs(catalogue=path)
    assert len({r.id for r in runs}) == 100
    assert {r.command for r in runs} == {f"{t} {i}" for t in "ab" for i in range(50)}
    with sqlite3.connect(path) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert con.execute("PRAGMA user_version").fetchone()[0] == cat.SCHEMA_VERSION
        assert con.execute("SELECT count(*) FROM run_controllers").fetchone()[0] == 100


def test_mat_export_sim_and_hil(tmp_path, db):
    from scipy.io import loadmat

    sim_id = cat.record_run("hil-sim", make_sim_folder(tmp_path / "sim"))
    hil_id = cat.record_run("hil", make_hil_folder(tmp_path / "hil"), controller="h2hinf")

    out = tmp_path / "sim.mat"
    assert _run_cli(["export", f"{sim_id}:pid", "--mat", "--out", str(out)]) == 0
    m = loadmat(out, squeeze_me=True, simplify_cells=True)
    assert m["t"].shape == (200,) and m["t"][1] == pytest.approx(0.01)
    assert m["roll_deg"].shape == (200,) and m["throttle"][0] == pytest.approx(0.5)
    assert m["units"]["roll_deg"] == "deg" and m["units"]["t"] == "s"
    assert m["units"]["throttle"] == "1"
    assert m["info"]["run_id"] == sim_id and m["info"]["controller"] == "pid"

    assert _run_cli(["export", hil_id, "--mat"]) == 0  # default: beside the .tlog
    m = loadmat(tmp_path / "hil" / "flight.mat", squeeze_me=True, simplify_cells=True)
    assert m["t"].size == 100 and m["t"][1] == pytest.approx(0.02)
    assert np.max(np.abs(m["roll_deg"])) == pytest.approx(3.0, abs=0.05)
    assert m["units"]["yaw_deg"] == "deg" and m["units"]["throttle"] == "1"
    assert m["throttle"][-1] == pytest.approx(0.6)
    for name in ("roll_deg", "pitch_deg", "yaw_deg", "roll_vane", "pitch_vane", "yaw_vane"):
        assert name in m and name in m["units"]

    assert _run_cli(["export", sim_id, "--mat"]) == 2  # two controllers: name one


def test_csv_export_is_tidy(tmp_path, db):
    import csv

    hil = make_hil_folder(tmp_path / "hil", n=40)
    out = tmp_path / "flight.csv"
    assert _run_cli(["export", str(hil), "--csv", "--out", str(out)]) == 0  # folder as RUN
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["time", "signal", "value", "unit"]
    signals = {r["signal"] for r in rows}
    assert {"roll_deg", "pitch_deg", "yaw_deg", "throttle"} <= signals
    assert len(rows) == 40 * len(signals)
    roll = [r for r in rows if r["signal"] == "roll_deg"]
    assert roll[0]["unit"] == "deg" and float(roll[1]["time"]) == pytest.approx(0.02)
    assert float(roll[5]["value"]) == pytest.approx(3.0 * math.sin(0.5), abs=1e-4)

    sim_id = cat.record_run("hil-sim", make_sim_folder(tmp_path / "sim"))
    assert _run_cli(["export", f"{sim_id}:h2hinf", "--csv", "--mat"]) == 0
    assert (tmp_path / "sim" / "timeseries_h2hinf_tidy.csv").is_file()
    assert (tmp_path / "sim" / "timeseries_h2hinf.mat").is_file()


def test_corrupt_or_missing_catalogue(tmp_path, capsys):
    missing = tmp_path / "none.sqlite"
    with pytest.raises(cat.CatalogueError, match="none.sqlite"):
        cat.list_runs(catalogue=missing)
    assert not missing.exists()

    bad = tmp_path / "bad.sqlite"
    junk = b"this is not an SQLite database, whatever it is\n" * 200
    bad.write_bytes(junk)
    for call in (lambda: cat.record_run("hil-sim", tmp_path, catalogue=bad),
                 lambda: cat.list_runs(catalogue=bad),
                 lambda: cat.get_run("x", catalogue=bad)):
        with pytest.raises(cat.CatalogueError, match=r"bad\.sqlite.*left as it is"):
            call()
    assert bad.read_bytes() == junk
    assert _run_cli(["runs", "list", "--catalogue", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
    assert bad.read_bytes() == junk
    assert cat.try_record_run("hil-sim", tmp_path, catalogue=bad) is None
    assert bad.read_bytes() == junk
    assert "bad.sqlite" in capsys.readouterr().err
    assert cat.try_record_run("hil-sim", tmp_path, catalogue=cat.OFF) is None
    assert not (tmp_path / cat.OFF).exists()

    foreign = tmp_path / "foreign.sqlite"
    with sqlite3.connect(foreign) as con:
        con.execute("CREATE TABLE t (x)")
    with pytest.raises(cat.CatalogueError, match="not a run catalogue"):
        cat.record_run("hil-sim", tmp_path, catalogue=foreign)


def test_hashes_follow_file_content(tmp_path, db):
    gains = tmp_path / "gains.json"
    gains.write_text('{"K": [1]}')
    a = cat.get_run(cat.record_run("hil-design", tmp_path, gains_file=gains,
                                   figures={"gain_norm": 1.0}))
    gains.write_text('{"K": [2]}')
    b = cat.get_run(cat.record_run("hil-design", tmp_path, gains_file=gains))
    assert a.gains_file == b.gains_file == str(gains.absolute())
    assert a.gains_sha256 != b.gains_sha256 and b.gains_sha256 == cat.file_sha256(gains)
    assert a.passed is None and a.peak_attitude_dev_deg is None
    assert cat.record_run("hil-design", tmp_path, params_file=tmp_path / "gone.toml")
    gone = cat.get_run("latest")
    assert gone.params_sha256 is None and gone.params_file == str(tmp_path / "gone.toml")
    with pytest.raises(ValueError, match="unknown run kind"):
        cat.record_run("sim", tmp_path)


def test_catalogue_is_found_in_the_users_data_folder_from_any_folder(tmp_path, monkeypatch):
    """Without a setting the catalogue is $XDG_DATA_HOME/saucer-hil/catalogue.sqlite (or
    ~/.local/share/saucer-hil/ without XDG_DATA_HOME), not relative to the working folder:
    a run recorded in one folder is listed from another, as a subprocess would see it."""
    import subprocess
    import sys
    from pathlib import Path

    monkeypatch.delenv(cat.CATALOGUE_ENV, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    expected = tmp_path / "data" / "saucer-hil" / "catalogue.sqlite"
    assert cat.catalogue_path() == expected
    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(project.parent)
    run_id = cat.record_run("hil-sim", make_sim_folder(project / "runs" / "sim-1"),
                            figures=json.loads((project / "runs" / "sim-1" /
                                                "summary.json").read_text()))
    assert expected.is_file() and not (project / "runs" / "catalogue.sqlite").exists()
    env = {k: v for k, v in os.environ.items() if k != cat.CATALOGUE_ENV}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    res = subprocess.run([sys.executable, "-m", "ground_station.cli", "runs", "show", run_id],
                         cwd=elsewhere, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert str(project / "runs" / "sim-1") in res.stdout

    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cat.catalogue_path() == tmp_path / "home/.local/share/saucer-hil/catalogue.sqlite"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/is/ignored")  # the XDG specification
    assert cat.catalogue_path().parent == tmp_path / "home/.local/share/saucer-hil"
    monkeypatch.setenv(cat.CATALOGUE_ENV, str(tmp_path / "set.sqlite"))
    assert cat.catalogue_path() == tmp_path / "set.sqlite"
    assert cat.catalogue_path(tmp_path / "given.sqlite") == tmp_path / "given.sqlite"
