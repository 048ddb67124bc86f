"""``hil-demo --lockstep`` end to end: the run folder it leaves is complete and readable."""

import json
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent


def test_demo_leaves_a_complete_run_folder(tmp_path, paper_gains):
    _, gains = paper_gains
    out = tmp_path / "run"
    r = subprocess.run([str(BIN / "hil-demo"), "--lockstep", "--out", str(out), "--gains",
                        str(gains), "--truth"], capture_output=True, text=True, timeout=400,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in ("flight.tlog", "flight.rrd", "attitude.png", "summary.json",
                 "timeseries.csv"):
        assert (out / name).stat().st_size > 0, name
    # pymavlink's mavlogdump reads the log
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--types", "ATTITUDE",
                           str(out / "flight.tlog")], capture_output=True, text=True,
                          timeout=120)
    assert dump.returncode == 0
    from ground_station.tlog import read_messages

    ours = sum(1 for _, m in read_messages(out / "flight.tlog") if m.get_type() == "ATTITUDE")
    # mavlogdump reads every ATTITUDE record the station logged (the stream is paced in wall
    # time, so how many there are depends on the machine's speed in lockstep)
    assert ours > 200 and dump.stdout.count("ATTITUDE {") == ours
    # rerun accepts the recording
    ver = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(out / "flight.rrd")],
                         capture_output=True, text=True, timeout=120,
                         env={"XDG_CONFIG_HOME": str(tmp_path), "XDG_DATA_HOME": str(tmp_path),
                              "PATH": "/usr/bin:/bin"})
    assert ver.returncode == 0, ver.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    hover = s["hover"]
    # the gust at 20 s is in the record and the vehicle recovers from it
    assert hover["peak_pitch_dev_deg"] > 3.0  # it leaned into the 3 m/s gust
    assert hover["settling_time_s"] is not None and hover["settling_time_s"] < 5.0
    assert "files in" in r.stdout
    # the figures the station computed live equal those of the replayed log (hil-gcs report)
    live = json.loads((out / "live_summary.json").read_text())
    rep = subprocess.run([str(BIN / "hil-gcs"), "report", str(out / "flight.tlog"), "--out",
                          str(tmp_path / "replay")], capture_output=True, text=True,
                         timeout=120)
    assert rep.returncode == 0, rep.stderr
    replayed = json.loads((tmp_path / "replay" / "summary.json").read_text())["attitude"]
    assert live == replayed
