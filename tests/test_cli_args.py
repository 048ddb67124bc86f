"""hil.cli_args and plant.atomic_io: light to import (hil-plant and hil-fc import them before
their links open), and the JSON writer's conversions and refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant.atomic_io import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "numba", "scipy", "cvxpy", "pymavlink", "control")


def test_importing_the_checks_pulls_in_nothing_heavy():
    code = ("import sys, hil.cli_args, plant.atomic_io; "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=60)  # fmt: skip
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_json_writer_converts_numpy_and_refuses_the_rest(tmp_path):
    target = tmp_path / "new-folder" / "doc.json"
    write_json_atomic(target, {"a": np.arange(3), "x": np.float64(1.5), "ok": np.bool_(True),
                               "poles": np.array([-1 + 2j, -3.0])})
    assert json.loads(target.read_text()) == {
        "a": [0, 1, 2], "x": 1.5, "ok": True,
        "poles": {"real": [-1.0, -3.0], "imag": [2.0, 0.0]}}
    with pytest.raises(TypeError, match="PosixPath is not JSON serializable"):
        write_json_atomic(target, {"path": Path(".")})
    assert json.loads(target.read_text())["x"] == 1.5  # the old file stands
    assert [p.name for p in target.parent.iterdir()] == ["doc.json"]  # no temporary file left


def test_written_files_get_the_mode_open_gives_not_mkstemps_0600(tmp_path):
    import os
    import stat

    mask = os.umask(0o027)
    try:
        import importlib

        import plant.atomic_io as aio

        aio = importlib.reload(aio)  # reads the umask at import
        aio.write_json_atomic(tmp_path / "summary.json", {"a": 1})
    finally:
        os.umask(mask)
        importlib.reload(aio)
    assert stat.S_IMODE((tmp_path / "summary.json").stat().st_mode) == 0o640
