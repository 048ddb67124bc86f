"""Bad options and files of ``hil-plant`` and ``hil-fc`` (issue 12 item 6): each is one line on
stderr naming the problem, exit 2, no traceback, before any run starts; ``--stats`` is written
atomically, also on SIGTERM and SIGINT.

Every case's process is started at once by one fixture (most stop in their argument checks, a
fraction of a second; those whose file is read with the kernels in a few seconds), so the whole
table costs about as much as its slowest case.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.hil_helpers import first_from_plant, free_port

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
NOTICE = "first run with these sources"  # hil.startup's one line on a cold cache


def _gains_doc() -> dict:
    """A well-formed gains document (values irrelevant: each case breaks one thing)."""
    return {
        "format": "saucer-hil-gains/1",
        "K": [[0.1] * 9 for _ in range(3)],
        "state_names": ["phi", "theta", "psi", "p", "q", "r", "int_phi", "int_theta",
                        "int_psi"],
        "trim": {"u": [0.5, 0.0, 0.0, 0.0]},
    }


def _write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def _cases(tmp: Path) -> dict[str, tuple[list[str], dict, str]]:
    """case id -> (command line, extra environment, text the error line must contain)."""
    from controller.design import ATT_STATE_NAMES

    folder = tmp / "a-folder"
    folder.mkdir()
    truncated_toml = _write(tmp / "truncated.toml", "[wind]\nspeed = [1.0, 2")
    bad_scenario = _write(tmp / "bad_scenario.toml", "[scenario]\nname = 'x'\nduration = 'soon'\n")
    gains = _gains_doc()
    gains["state_names"] = list(ATT_STATE_NAMES)
    truncated_gains = _write(tmp / "truncated_gains.json", json.dumps(gains)[:60])
    nan_gains = dict(gains, K=[[math.nan] * 9] + gains["K"][1:])
    nan_k = _write(tmp / "nan_gains.json", json.dumps(nan_gains))  # json writes NaN
    huge_k = _write(tmp / "huge_gains.json",
                    json.dumps(dict(gains, K=[[1e30] * 9] + gains["K"][1:])))
    big_k = _write(tmp / "big_gains.json",
                   json.dumps(dict(gains, K=[[2e4] * 9] + gains["K"][1:])))
    list_gains = _write(tmp / "list_gains.json", "[1, 2, 3]")
    bad_key = _write(tmp / "bad.key", "not a key")

    def plant(*args: str) -> list[str]:
        return ["hil-plant", "--link", f"tcpin:127.0.0.1:{free_port()}", *args]

    def fc(*args: str) -> list[str]:
        return ["hil-fc", "--sim", f"tcp:127.0.0.1:{free_port()}",
                "--gcs", f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", *args]

    def fc_gains(path: str) -> tuple[list[str], dict]:
        return fc("--truth"), {"SAUCER_GAINS": path}

    return {
        "plant-duration-nan": (plant("--duration", "nan"), {}, "--duration"),
        "plant-duration-negative": (plant("--duration", "-1"), {}, "--duration"),
        "plant-duration-zero": (plant("--duration", "0"), {}, "--duration"),
        "plant-duration-text": (plant("--duration", "soon"), {}, "--duration"),
        "plant-failsafe-nan": (plant("--failsafe-timeout", "nan"), {}, "--failsafe-timeout"),
        "plant-seed-negative": (plant("--seed", "-1"), {}, "--seed"),
        "plant-baud-zero": (plant("--baud", "0"), {}, "--baud"),
        "plant-rt-priority": (plant("--rt-priority", "0"), {}, "--rt-priority"),
        "plant-scenario-folder": (plant("--scenario", str(folder)), {}, "is a folder"),
        "plant-scenario-missing": (plant("--scenario", str(tmp / "no.toml")), {},
                                   "no such file"),
        "plant-scenario-truncated": (plant("--scenario", truncated_toml), {}, "truncated.toml"),
        "plant-scenario-bad-value": (plant("--scenario", bad_scenario), {}, "bad_scenario"),
        "plant-params-folder": (plant("--params", str(folder)), {}, "is a folder"),
        "plant-params-truncated": (plant("--params", truncated_toml), {}, "truncated.toml"),
        "plant-stats-folder": (plant("--stats", str(folder)), {}, "is a folder"),
        "plant-stats-no-folder": (plant("--stats", str(tmp / "none" / "s.json")), {},
                                  "no such folder"),
        "plant-serial-missing": (["hil-plant", "--link", "/dev/ttyNOSUCH0"], {},
                                 "does not exist"),
        "fc-duration-nan": (fc("--duration", "nan"), {}, "--duration"),
        "fc-duration-zero": (fc("--duration", "0"), {}, "--duration"),
        "fc-log-interval-negative": (fc("--log-interval", "-1"), {}, "--log-interval"),
        "fc-baud-negative": (fc("--baud", "-5"), {}, "--baud"),
        "fc-gcs-sysid-zero": (fc("--gcs-sysid", "0"), {}, "--gcs-sysid"),
        "fc-gcs-sysid-300": (fc("--gcs-sysid", "300"), {}, "--gcs-sysid"),
        "fc-law-spec": (fc("--law", "nonsense"), {}, "--law"),
        "fc-law-missing-module": (fc("--law", "no_such_module:make"), {}, "no_such_module"),
        "fc-signing-key-folder": (fc("--signing-key", str(folder)), {}, "is a folder"),
        "fc-signing-key-missing": (fc("--signing-key", str(tmp / "no.key")), {},
                                   "no such file"),
        "fc-signing-key-bad": (fc("--signing-key", bad_key), {}, "signing key"),
        "fc-gains-folder": (*fc_gains(str(folder)), "is a folder"),
        "fc-gains-missing": (*fc_gains(str(tmp / "none.json")), "no such file"),
        "fc-gains-truncated": (*fc_gains(truncated_gains), "not valid JSON"),
        "fc-gains-not-an-object": (*fc_gains(list_gains), "not a gains file"),
        "fc-gains-nan": (*fc_gains(nan_k), "finite"),
        "fc-gains-1e30": (*fc_gains(huge_k), "sane bound"),
        "fc-gains-2e4": (*fc_gains(big_k), "sane bound"),
    }


def _case_ids() -> list[str]:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return list(_cases(Path(d)))


CASE_IDS = _case_ids()


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """case id -> (exit code, stderr) of every case, all started at once."""
    tmp = tmp_path_factory.mktemp("cli")
    cases = _cases(tmp)
    procs = {}
    for cid, (args, env, _) in cases.items():
        e = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT), **env)
        procs[cid] = subprocess.Popen(
            [str(BIN / args[0]), *args[1:]], env=e, cwd=tmp, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
            start_new_session=True)  # fmt: skip
    out = {}
    for cid, p in procs.items():
        try:
            _, err = p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            _, err = p.communicate()
            err += "\n(still running after 120 s: killed)"
        out[cid] = (p.returncode, err, cases[cid][2])
    return out


@pytest.mark.parametrize("case", CASE_IDS)
def test_bad_input_is_one_line_and_exit_2(outcomes, case):
    code, err, needle = outcomes[case]
    prog = case.split("-")[0]
    prog = {"plant": "hil-plant", "fc": "hil-fc"}[prog]
    assert "Traceback" not in err, err
    assert code == 2, (code, err[-2000:])
    lines = [x for x in err.splitlines() if x.startswith(f"{prog}: ") and NOTICE not in x]
    assert len(lines) == 1, err[-2000:]
    assert needle in lines[0], lines[0]


def _wait_for_line(path: Path, text: str, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists() and text in path.read_text():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_plant_writes_its_stats_on_a_signal_during_a_run(tmp_path, sig):
    stats = tmp_path / "stats.json"
    log = tmp_path / "plant.log"
    port = free_port()
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "hil-plant"), "--realtime", "--link", f"tcpin:127.0.0.1:{port}",
             "--stats", str(stats)], stdout=fh, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=dict(os.environ, MAVLINK20="1"))  # fmt: skip
        try:
            # the run has started
            assert first_from_plant(port, "HIL_SENSOR", 120) is not None, log.read_text()
            p.send_signal(sig)
            assert p.wait(10) == 0, log.read_text()
        finally:
            if p.poll() is None:
                p.kill()
    doc = json.loads(stats.read_text())
    assert doc["steps"] > 0 and doc["sim_time_s"] > 0.0
    assert not list(tmp_path.glob(".stats.json.*")), "a temporary file was left behind"


def test_plant_writes_its_stats_on_sigterm_while_booting(tmp_path):
    """SIGTERM before the kernels are in: the stats of no run are still written (exit 0)."""
    stats = tmp_path / "stats.json"
    log = tmp_path / "plant.log"
    env = dict(os.environ, MAVLINK20="1", NUMBA_CACHE_DIR=str(tmp_path / "cold-cache"))
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "hil-plant"), "--link", f"tcpin:127.0.0.1:{free_port()}",
             "--stats", str(stats)], stdout=fh, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=env)  # fmt: skip
        try:
            assert _wait_for_line(log, "while the kernels load", 30), log.read_text()
            p.send_signal(signal.SIGTERM)
            assert p.wait(10) == 0, log.read_text()
        finally:
            if p.poll() is None:
                p.kill()
    doc = json.loads(stats.read_text())
    assert doc["steps"] == 0


def test_fc_stops_on_sigterm_while_booting(tmp_path):
    log = tmp_path / "fc.log"
    env = dict(os.environ, MAVLINK20="1", NUMBA_CACHE_DIR=str(tmp_path / "cold-cache"))
    with open(log, "w") as fh:
        p = subprocess.Popen(
            [str(BIN / "hil-fc"), "--truth", "--sim", f"tcp:127.0.0.1:{free_port()}",
             "--gcs", f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"],
            stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
            cwd=tmp_path)  # fmt: skip
        try:
            assert _wait_for_line(log, "opened", 30), log.read_text()
            p.send_signal(signal.SIGTERM)
            assert p.wait(10) == 0, log.read_text()
        finally:
            if p.poll() is None:
                p.kill()
    assert "Traceback" not in log.read_text()
