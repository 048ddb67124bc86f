"""Command-line checks shared by the console scripts: bad options and files end in one line.

Every command (``hil-sim``, ``hil-sim campaign``, ``hil-demo``, ``hil-gcs ...``) checks its
values and its files before the run starts, and a problem is one line on stderr naming the
option or the file and what is wrong with it, with exit status :data:`EXIT_USAGE` (2), as
argparse does for a usage error, never a traceback (docs/safety.md).

- :class:`Parser`: an ``argparse.ArgumentParser`` whose errors are that one line;
- ``type=`` converters for options: :func:`positive_float`, :func:`non_negative_float`,
  :func:`finite_float`, :func:`positive_int`, :func:`seed`, :func:`port`;
- :func:`input_file_problem`, :func:`output_folder_problem`, :func:`output_file_problem`:
  what is wrong with a path (None if nothing), for the files a run reads and writes.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import NoReturn

EXIT_USAGE = 2
SEED_MAX = 2**63 - 1  # what a campaign file takes (numpy seeds any non-negative integer)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line: ``PROG: problem (see
    --help)``, as hil.process_args.OneLineParser of hil-plant and hil-fc."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: {message} (see --help)\n")


def fail(prog: str, message: str) -> int:
    """Print ``PROG: MESSAGE`` on one line to stderr; return :data:`EXIT_USAGE`."""
    print(f"{prog}: {' '.join(str(message).split())}", file=sys.stderr)
    return EXIT_USAGE


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def finite_float(text: str) -> float:
    """A finite number (NaN and infinities refused)."""
    return _number(text)


def positive_float(text: str) -> float:
    """A finite number > 0 (a duration, an altitude, a speed)."""
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be greater than 0")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must not be negative")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def seed(text: str) -> int:
    """A random seed: an integer in [0, 2**32 - 1]."""
    value = _integer(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text!r} is not a seed in [0, {SEED_MAX}]")
    return value


def port(text: str) -> int:
    """A TCP/UDP port number in [1, 65535]."""
    value = _integer(text)
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port in [1, 65535]")
    return value


def input_file_problem(path: str | os.PathLike, what: str) -> str | None:
    """What keeps ``path`` from being read as ``what`` (e.g. "scenario"), or None."""
    p = Path(path)
    if p.is_dir():
        return f"{what} {p}: is a folder, not a file"
    if not p.exists():
        return f"{what} {p}: no such file"
    if not os.access(p, os.R_OK):
        return f"{what} {p}: cannot be read (permission denied)"
    return None


def looks_like_path(text: str) -> bool:
    """Whether a NAME-or-FILE argument names a file (it exists, has a folder or a suffix)."""
    return Path(text).exists() or os.sep in text or Path(text).suffix != ""


def _os_reason(exc: OSError) -> str:
    return (exc.strerror or str(exc)).lower()


def output_folder_problem(path: str | os.PathLike, what: str = "output folder") -> str | None:
    """What keeps files from being written in the folder ``path``, or None.

    The folder is made if missing and a scratch file created and removed in it: permissions,
    read-only file systems and paths through a file all show, for root too."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{what} {p}: is a file, not a folder"
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"{what} {p}: cannot be made ({_os_reason(exc)})"
    try:
        with tempfile.TemporaryFile(dir=p, prefix=".write-check-"):
            pass
    except OSError as exc:
        return f"{what} {p}: not writable ({_os_reason(exc)})"
    return None


def output_file_problem(path: str | os.PathLike, what: str) -> str | None:
    """What keeps the file ``path`` from being written (its folder made if missing), or
    None."""
    p = Path(path)
    if p.is_dir():
        return f"{what} {p}: is a folder, not a file"
    problem = output_folder_problem(p.absolute().parent, f"{what} {p}: folder")
    if problem is None and p.exists():
        try:
            with open(p, "ab"):
                pass
        except OSError as exc:
            return f"{what} {p}: not writable ({_os_reason(exc)})"
    return problem
