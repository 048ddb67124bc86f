"""A station's ``.rrd`` stays readable when the station dies without closing it.

Rerun writes an ``.rrd``'s footer (its manifest of chunks, which ``rerun rrd verify`` requires)
only when the file sink is closed; rerun-sdk has no periodic footer. A station killed with
SIGKILL (or by the OOM killer) therefore leaves a file without one. So each station that writes
an ``.rrd`` starts a guard: a small process of its own session whose standard input is a pipe
from the station. The station writes ``closed`` to it once the recording is finalized; if the
pipe ends without that word, the station died, and the guard completes the file with
``rerun rrd migrate`` (which reads a file without footer, a truncated last chunk included, and
writes it again with one), on a copy, then renames the copy over the original.

``python -m ground_station.rrd_guard --repair FILE`` completes a file by hand.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

CLOSED = b"closed\n"


class RrdGuard:
    """The guard process of one ``.rrd`` (see the module docstring).

    Parameters
    ----------
    rrd : str or Path
        The file the station is writing.
    """

    def __init__(self, rrd: str | os.PathLike) -> None:
        self.rrd = Path(rrd).absolute()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ground_station.rrd_guard", str(self.rrd)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=None,
            start_new_session=True,  # survives a kill of the station's process group
        )

    def closed(self) -> None:
        """The recording was finalized: tell the guard to exit without touching the file."""
        try:
            self.proc.stdin.write(CLOSED)
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def repair(rrd: Path) -> str | None:
    """Rewrite ``rrd`` with a footer; return None on success, else why it failed.

    The original is replaced only by a migrated copy that ``rerun rrd verify`` accepts."""
    from ground_station.rerun_view import rerun_cli

    if not rrd.is_file() or rrd.stat().st_size == 0:
        return f"{rrd}: no recording to complete"
    work = Path(tempfile.mkdtemp(prefix=f".{rrd.name}.", dir=rrd.parent))
    try:
        copy = work / rrd.name
        shutil.copyfile(rrd, copy)
        cli = rerun_cli()
        for argv in ([cli, "rrd", "migrate", str(copy)], [cli, "rrd", "verify", str(copy)]):
            r = subprocess.run(argv, capture_output=True, text=True, timeout=600)
            if r.returncode != 0:
                lines = (r.stderr or r.stdout).strip().splitlines()
                return f"{rrd}: {argv[2]} failed: {lines[-1] if lines else r.returncode}"
        os.replace(copy, rrd)
        return None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the guard process (and of ``--repair`` by hand)."""
    ap = argparse.ArgumentParser(prog="python -m ground_station.rrd_guard",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("rrd", help="the .rrd file")
    ap.add_argument("--repair", action="store_true", help="complete the file now and exit")
    a = ap.parse_args(argv)
    rrd = Path(a.rrd)
    if not a.repair:
        # the terminal's Ctrl-C is for the station, which then closes its recording itself
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        said = sys.stdin.buffer.read()
        if said.endswith(CLOSED):
            return 0
    problem = repair(rrd)
    if problem is not None:
        print(f"rrd guard: {problem}", file=sys.stderr)
        return 1
    print(f"rrd guard: completed {rrd} (the station stopped without closing it)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
