"""Bad options and files end in one line naming the problem and exit 2, before the run starts.

For ``hil-gcs`` (every subcommand), ``hil-sim``, ``hil-sim campaign`` and ``hil-demo``; each
case is run in this process through the command's ``main`` (an exception would fail the test),
and a few again as console scripts to show there is no traceback on the real command line.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from apps import campaign_cli, sim_cli
from ground_station import cli as gcs_cli
from ground_station import demo
from sim import campaign

MAINS = {"hil-gcs": gcs_cli.main, "hil-sim": sim_cli.main, "hil-demo": demo.main,
         "hil-sim campaign": campaign_cli.campaign_main}
BIN = Path(sys.executable).parent


@pytest.fixture
def files(tmp_path):
    """Bad inputs: a folder, a plain file, malformed TOML and JSON, a tiny .tlog."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "plain").write_text("x")
    (tmp_path / "bad.toml").write_text("not = [toml")
    (tmp_path / "bad.json").write_text('{"K": [1,')
    (tmp_path / "flight.tlog").write_bytes(b"")
    return tmp_path


# (command, argv with {d} for the temporary folder, words the one line must hold)
CASES = [
    ("hil-gcs", "monitor --out {d}/plain", "--out {d}/plain: is a file"),
    ("hil-gcs", "monitor --out {d}/plain/run", "cannot be made (not a directory)"),
    ("hil-gcs", "monitor --out /proc/saucer-run", "--out /proc/saucer-run: cannot be made"),
    ("hil-gcs", "monitor --out {d}/run --rrd {d}/folder", "--rrd {d}/folder: is a folder"),
    ("hil-gcs", "monitor --duration nan", "--duration: 'nan' is not a finite number"),
    ("hil-gcs", "monitor --duration -1", "--duration: '-1' must be greater than 0"),
    ("hil-gcs", "monitor --duration 0", "--duration: '0' must be greater than 0"),
    ("hil-gcs", "monitor --out {d}/run --signing-key {d}/nokey", "--signing-key {d}/nokey: no "),
    ("hil-gcs", "monitor --grpc-port 70000", "'70000' is not a port"),
    ("hil-gcs", "replay {d}/missing.tlog", "log {d}/missing.tlog: no such file"),
    ("hil-gcs", "replay {d}/folder", "log {d}/folder: is a folder"),
    ("hil-gcs", "replay {d}/flight.tlog --speed 0", "--speed: '0' must be greater than 0"),
    ("hil-gcs", "replay {d}/flight.tlog --rrd {d}/folder", "--rrd {d}/folder: is a folder"),
    ("hil-gcs", "report {d}/folder", "log {d}/folder: is a folder"),
    ("hil-gcs", "report {d}/flight.tlog --out {d}/plain", "--out {d}/plain: is a file"),
    ("hil-gcs", "report {d}/flight.tlog --gust-time nan", "--gust-time: 'nan' is not a finite"),
    ("hil-gcs", "takeoff --alt nan", "--alt: 'nan' is not a finite number"),
    ("hil-gcs", "takeoff --alt -3", "--alt: '-3' must be greater than 0"),
    ("hil-gcs", "takeoff --timeout 0", "--timeout: '0' must be greater than 0"),
    ("hil-gcs", "land --timeout nan", "--timeout: 'nan' is not a finite number"),
    ("hil-gcs", "mission {d}/x.plan --timeout -1", "--timeout: '-1' must be greater than 0"),
    ("hil-gcs", "runs list --limit 0", "--limit: '0' must be at least 1"),
    ("hil-gcs", "export {d}/folder --csv --out {d}/folder", "--out {d}/folder: is a folder"),
    ("hil-sim", "--scenario {d}/folder", "--scenario {d}/folder: is a folder"),
    ("hil-sim", "--scenario {d}/bad.toml", "bad.toml: not valid TOML"),
    ("hil-sim", "--scenario {d}/missing.toml", "--scenario {d}/missing.toml: no such file"),
    ("hil-sim", "--params {d}/folder", "--params {d}/folder: is a folder"),
    ("hil-sim", "--params {d}/bad.toml", "bad.toml: not valid TOML"),
    ("hil-sim", "--gains {d}/folder", "--gains {d}/folder: is a folder"),
    ("hil-sim", "--gains {d}/bad.json", "bad.json: not valid JSON"),
    ("hil-sim", "--out {d}/plain --gains {d}/new.json", "--out {d}/plain: is a file"),
    ("hil-sim", "--controllers h2hinf,lqr", "--controllers 'h2hinf,lqr': unknown 'lqr'"),
    ("hil-sim", "--gains {d}/plain/g.json", "folder {d}/plain: is a file, not a folder"),
    ("hil-sim campaign", "--seed -1", "--seed: '-1' is not a seed"),
    ("hil-sim campaign", "--duration nan", "--duration: 'nan' is not a finite number"),
    ("hil-sim campaign", "--duration 0", "--duration: '0' must be greater than 0"),
    ("hil-sim campaign", "--flights 0", "--flights: '0' must be at least 1"),
    ("hil-sim campaign", "--threads 0", "--threads: '0' must be at least 1"),
    ("hil-sim campaign", "{d}/folder", "campaign {d}/folder: is a folder"),
    ("hil-sim campaign", "{d}/bad.toml", "bad.toml: not valid TOML"),
    ("hil-sim campaign", "{d}/missing.toml", "campaign {d}/missing.toml: no such file"),
    ("hil-sim campaign", "--out {d}/plain --gains {d}/new.json", "--out {d}/plain: is a file"),
    ("hil-sim campaign", "--gains {d}/bad.json", "bad.json: not valid JSON"),
    ("hil-demo", "--alt nan", "--alt: 'nan' is not a finite number"),
    ("hil-demo", "--alt -1", "--alt: '-1' must be greater than 0"),
    ("hil-demo", "--timeout 0", "--timeout: '0' must be greater than 0"),
    ("hil-demo", "--scenario {d}/folder", "--scenario {d}/folder: is a folder"),
    ("hil-demo", "--scenario {d}/bad.toml", "bad.toml: not valid TOML"),
    ("hil-demo", "--gains {d}/folder", "--gains {d}/folder: is a folder"),
    ("hil-demo", "--gains {d}/bad.json", "bad.json: not valid JSON"),
    ("hil-demo", "--out {d}/plain --gains {d}/new.json", "--out {d}/plain: is a file"),
]


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line, got:\n{err}"
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(("command", "argv", "words"), CASES,
                         ids=[f"{c} {a}" for c, a, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(command, argv, words, files, capsys, monkeypatch):
    monkeypatch.chdir(files)  # nothing a case might write lands in the repository
    args = argv.format(d=files).split()
    try:
        rc = MAINS[command](args)
    except SystemExit as stop:  # argparse's usage errors
        rc = stop.code
    err = capsys.readouterr().err
    line = one_line(err)
    assert rc == 2, err
    assert line.startswith(f"{command} ") or line.startswith(f"{command}: "), line
    assert words.format(d=files) in line, line
    assert not (files / "run").exists() and not (files / "new.json").exists()
    assert not (files / "runs").exists(), "a run folder was made before the check"


@pytest.mark.parametrize("argv", [
    ["hil-gcs", "monitor", "--out", "{d}/plain"],
    ["hil-sim", "--scenario", "{d}/folder"],
    ["hil-sim", "campaign", "--seed", "-1"],
    ["hil-demo", "--alt", "nan"],
], ids=" ".join)
def test_console_scripts_print_no_traceback(argv, files):
    exe = BIN / argv[0]
    if not exe.exists():
        pytest.skip(f"{argv[0]} not installed")
    env = dict(os.environ, MAVLINK20="1", SAUCER_CATALOGUE="off")
    res = subprocess.run([str(exe), *(a.format(d=files) for a in argv[1:])], cwd=files,
                         capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2, res.stderr
    one_line(res.stderr)


# --- docs/reference.md: regenerated in memory and compared byte for byte --------------------


def _reference():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "docs" / "update_reference.py"
    spec = importlib.util.spec_from_file_location("update_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def reference():
    """docs/update_reference.py, with each command's --help taken once."""
    import functools

    module = _reference()
    module.cached_help = functools.cache(module.help_text)
    return module


def test_reference_page_is_what_the_commands_print_now(reference):
    page = reference.PAGE.read_text()
    stale = reference.stale(page, reference.cached_help)
    assert stale == [], (f"docs/reference.md is stale for {stale}: run "
                         ".venv/bin/python docs/update_reference.py")
    assert reference.render(page, reference.cached_help) == page


def test_reference_check_fails_when_an_option_is_added(reference):
    page = reference.PAGE.read_text()

    def with_new_option(command: str) -> str:
        extra = "\n  --new-option X  an option added without refreshing the page"
        return reference.cached_help(command) + (extra if command == "hil-gcs land" else "")

    assert reference.stale(page, with_new_option) == ["hil-gcs land"]
    diff = reference.stale_diff(page, "hil-gcs land", with_new_option).splitlines()
    assert [line for line in diff if line[:1] in "+-" and line[:3] not in ("+++", "---")] == [
        "+  --new-option X  an option added without refreshing the page"]  # what --check shows
    refreshed = reference.render(page, with_new_option)
    assert refreshed != page and "--new-option X" in refreshed
    assert reference.stale(refreshed, with_new_option) == []


def test_reference_has_a_section_for_every_command(reference):
    assert set(reference.subcommands()) <= set(reference.COMMANDS)
    page = reference.PAGE.read_text()
    without = page.replace("### hil-gcs mission\n", "### mission\n")
    with pytest.raises(ValueError, match="hil-gcs mission"):
        reference.render(without, reference.cached_help)
    assert "hil-gcs mission" in reference.stale(without, reference.cached_help)


# --- run files are whole or absent --------------------------------------------------------------


class _Interrupted(Exception):
    pass


def test_run_tables_are_written_whole_or_not_at_all(tmp_path):
    """A writer interrupted half-way leaves the old file (or none) and no temporary file."""
    from ground_station.export import atomic_file

    class HalfRecord:
        def write_csv(self, path):
            Path(path).write_text("t [s],roll_deg [deg]\n0,1\n")
            raise _Interrupted

    table = tmp_path / "timeseries_h2hinf.csv"
    with pytest.raises(_Interrupted):
        sim_cli.write_csv_atomic(HalfRecord(), table)
    assert list(tmp_path.iterdir()) == []

    tidy = tmp_path / "timeseries.csv"
    tidy.write_text("old\n")
    with pytest.raises(_Interrupted), atomic_file(tidy) as fh:
        fh.write("time,signal,value,unit\n")
        raise _Interrupted
    assert tidy.read_text() == "old\n" and list(tmp_path.iterdir()) == [tidy]
    with atomic_file(tidy) as fh:
        fh.write("new\n")
    assert tidy.read_text() == "new\n" and list(tmp_path.iterdir()) == [tidy]

    rows = [dict.fromkeys(campaign.CSV_COLUMNS, 1.0)]
    flights = tmp_path / "flights.csv"
    campaign.write_table(rows, flights)
    assert campaign.read_table(flights)[0][campaign.CSV_COLUMNS[0]] == "1.0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flights.csv", "timeseries.csv"]
