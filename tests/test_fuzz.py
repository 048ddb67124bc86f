"""The CI cut of ``make fuzz``: every receiver, 10k frames in-process (fewer for the slow
estimator path) and a short run over a real socket; no crash, no hang, invariants hold."""

from __future__ import annotations

import os

import pytest

from harness import fuzz

FRAMES = int(os.environ.get("FUZZ_CI_FRAMES", "10000"))


@pytest.fixture(scope="module", autouse=True)
def _gains(paper_gains, tmp_path_factory):
    old = os.environ.get("SAUCER_GAINS")
    os.environ["SAUCER_GAINS"] = str(paper_gains[1])
    yield
    if old is None:
        os.environ.pop("SAUCER_GAINS", None)
    else:
        os.environ["SAUCER_GAINS"] = old


@pytest.mark.parametrize("name", list(fuzz.RECEIVERS))
def test_receiver_survives_the_fuzzer(name, tmp_path):
    share = fuzz.RECEIVERS[name].share
    reports = [fuzz.run_receiver(name, FRAMES // share, seed=2, workdir=tmp_path),
               fuzz.run_receiver(name, 400 // share, seed=2, socket_run=True,
                                 workdir=tmp_path)]  # fmt: skip
    for r in reports:
        print("\n".join(r.lines()))
        assert r.crashes == 0 and r.hangs == 0 and r.violations == 0, r.examples
        assert r.state_finite is not False
        assert r.accepted > 0.4 * r.frames, "the valid frames must get through"
        assert sum(r.rejected.values()) > 0, "the bad ones must be refused"
    main = reports[0]
    assert {"bad_crc", "malformed", "unknown_id"} <= set(main.rejected), main.rejected
    if name != "station":  # the station logs what it hears; the others judge values
        assert "invalid" in main.rejected, main.rejected
    if name == "fc-ground-signed":
        assert {"unsigned", "bad_signature"} <= set(main.rejected), main.rejected


def test_same_seed_same_frames():
    import random

    def frames(seed, key=None):
        g = fuzz.FrameGenerator(random.Random(seed), fuzz._valid_ground, (255, 190), key)
        g.t_usec = 0
        return [g.next()[1] for _ in range(300)]

    assert frames(4) == frames(4) and frames(4) != frames(5)
    # signed: the timestamps (and so the signatures) come from a fixed clock, not the wall's
    signed = frames(4, fuzz.SIGNING_KEY)
    assert signed == frames(4, fuzz.SIGNING_KEY) and signed != frames(4)


def test_signed_receiver_accepts_the_same_frames_each_run(tmp_path):
    """Same seed, same bytes, same verdicts: a count that moved between runs once hid a bug
    (frames behind a bad one refused as their own replays)."""
    runs = [fuzz.run_receiver("fc-ground-signed", 1500, seed=3, workdir=tmp_path)
            for _ in range(2)]  # fmt: skip
    assert runs[0].accepted == runs[1].accepted and runs[0].rejected == runs[1].rejected
    valid = sum(runs[0].by_category.get(c, 0) for c in ("valid", "flood", "time_jump"))
    assert runs[0].accepted >= 0.9 * valid, (runs[0].accepted, valid, runs[0].rejected)


def test_the_harness_sees_a_receiver_that_takes_bad_commands(tmp_path, monkeypatch):
    class Unvalidated(fuzz.PlantSim):
        name = "plant-unvalidated"

        def __init__(self, url, workdir):
            super().__init__(url, workdir)
            self.link.validator = None  # what the fuzzer must catch

    monkeypatch.setitem(fuzz.RECEIVERS, Unvalidated.name, Unvalidated)
    r = fuzz.run_receiver(Unvalidated.name, 3000, seed=1, workdir=tmp_path)
    assert r.violations > 0 or r.crashes > 0, r.lines()


def test_command_line_prints_per_receiver_counts(capsys):
    assert fuzz.main(["--frames", "600", "--socket-frames", "0", "--jobs", "1",
                      "--receiver", "plant-sim", "--receiver", "station"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    for word in ("plant-sim (in-process)", "station (in-process)", "rejected by reason",
                 "crashes 0, hangs 0", "vehicle state finite: yes", "PASS"):  # fmt: skip
        assert word in out, out
