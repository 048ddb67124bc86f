"""Command-line checks of every console script: a bad option or file ends in one line.

Every command (``hil-plant``, ``hil-fc``, ``hil-sim``, ``hil-sim campaign``, ``hil-demo``,
``hil-gcs ...``) checks its values and its files before the run starts, and a problem is one
line on stderr naming the option or the file and what is wrong with it, with exit status
:data:`EXIT_USAGE` (2), as argparse does for a usage error, never a traceback (docs/safety.md).

- :class:`Parser`: an ``argparse.ArgumentParser`` whose errors are that one line;
- ``type=`` converters for values: :func:`finite_float`, :func:`positive_float` (durations and
  periods in seconds too), :func:`non_negative_float`, :func:`positive_int`, :func:`seed`,
  :func:`port`, :func:`sysid`, :func:`factory_spec`;
- what is wrong with a path (None if nothing), for the files a run reads and writes:
  :func:`input_file_problem`, :func:`output_folder_problem`, :func:`output_file_problem`
  (:func:`looks_like_path` tells a scenario or campaign FILE from a NAME);
- the same checks as ``type=`` converters, for commands that check their paths while parsing:
  :func:`readable_file`, :func:`scenario_arg`, :func:`writable_file`;
- :func:`write_json_atomic` (from :mod:`plant.atomic_io`) for the files they write.

Light on purpose: ``hil-plant`` and ``hil-fc`` import it before their links open, so it imports
the standard library only (no numpy, no numba).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import NoReturn

from plant.atomic_io import write_json_atomic

__all__ = [
    "EXIT_USAGE",
    "SEED_MAX",
    "Parser",
    "factory_spec",
    "fail",
    "finite_float",
    "input_file_problem",
    "looks_like_path",
    "non_negative_float",
    "output_file_problem",
    "output_folder_problem",
    "port",
    "positive_float",
    "positive_int",
    "readable_file",
    "scenario_arg",
    "seed",
    "sysid",
    "writable_file",
    "write_json_atomic",
]

EXIT_USAGE = 2
SEED_MAX = 2**63 - 1  # what a campaign file takes (numpy seeds any non-negative integer)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line: ``PROG: problem (see
    --help)``, exit status :data:`EXIT_USAGE`."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: {message} (see --help)\n")


def fail(prog: str, message: str) -> int:
    """Print ``PROG: MESSAGE`` on one line to stderr; return :data:`EXIT_USAGE`."""
    print(f"{prog}: {' '.join(str(message).split())}", file=sys.stderr)
    return EXIT_USAGE


# --- values -------------------------------------------------------------------------------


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
    """A finite number > 0 (a duration or period in seconds, an altitude, a speed)."""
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
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (a count, a baud rate)."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def _in_range(text: str, low: int, high: int, what: str) -> int:
    value = _integer(text)
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what} in [{low}, {high}]")
    return value


def seed(text: str) -> int:
    """A random seed: an integer in [0, :data:`SEED_MAX`] (2**63 - 1), as numpy takes one."""
    return _in_range(text, 0, SEED_MAX, "a seed")


def port(text: str) -> int:
    """A TCP/UDP port number in [1, 65535]."""
    return _in_range(text, 1, 65535, "a port")


def sysid(text: str) -> int:
    """A MAVLink system id in [1, 255]."""
    return _in_range(text, 1, 255, "a system id")


def factory_spec(text: str) -> str:
    """``MODULE:CALLABLE``, checked for its form only (it is imported later, with the
    kernels)."""
    module, sep, attr = text.partition(":")
    if not sep or not module or not attr or not all(
            part.isidentifier() for part in (*module.split("."), attr)):
        raise argparse.ArgumentTypeError(f"{text!r}: expected MODULE:CALLABLE")
    return text


# --- paths --------------------------------------------------------------------------------


def _named(what: str, path: Path) -> str:
    return f"{what} {path}" if what else str(path)


def _os_reason(exc: OSError) -> str:
    return (exc.strerror or str(exc)).lower()


def input_file_problem(path: str | os.PathLike, what: str = "") -> str | None:
    """What keeps ``path`` from being read as ``what`` (e.g. "scenario", "--params"), or None.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    what : str
        What the file is, to start the message with ("" for the path alone).
    """
    p = Path(path)
    if p.is_dir():
        return f"{_named(what, p)}: is a folder, not a file"
    if not p.exists():
        return f"{_named(what, p)}: no such file"
    if not os.access(p, os.R_OK):
        return f"{_named(what, p)}: cannot be read (permission denied)"
    return None


def looks_like_path(text: str) -> bool:
    """Whether a NAME-or-FILE argument names a file (it exists, has a folder or a suffix)."""
    return Path(text).exists() or os.sep in text or Path(text).suffix != ""


def output_folder_problem(path: str | os.PathLike, what: str = "output folder",
                          make: bool = True) -> str | None:
    """What keeps files from being written in the folder ``path``, or None.

    The folder is made if missing (unless ``make`` is false: then a missing folder is the
    problem) and a scratch file is created and removed in it: permissions, read-only file
    systems and paths through a file all show, for root too (``os.access`` would not)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{_named(what, p)}: is a file, not a folder"
    if not p.exists() and not make:
        return f"{_named(what, p)}: no such folder"
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"{_named(what, p)}: cannot be made ({_os_reason(exc)})"
    try:
        with tempfile.TemporaryFile(dir=p, prefix=".write-check-"):
            pass
    except OSError as exc:
        return f"{_named(what, p)}: not writable ({_os_reason(exc)})"
    return None


def output_file_problem(path: str | os.PathLike, what: str = "",
                        make: bool = True) -> str | None:
    """What keeps the file ``path`` from being written, or None: its folder is checked as
    :func:`output_folder_problem` does (made if missing unless ``make`` is false), and the file
    itself opened for appending if it exists."""
    p = Path(path)
    if p.is_dir():
        return f"{_named(what, p)}: is a folder, not a file"
    problem = output_folder_problem(p.absolute().parent, f"{_named(what, p)}: folder", make)
    if problem is None and p.exists():
        try:
            with open(p, "ab"):
                pass
        except OSError as exc:
            return f"{_named(what, p)}: not writable ({_os_reason(exc)})"
    return problem


def _checked(problem: str | None, text: str) -> str:
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def readable_file(text: str) -> str:
    """``type=``: an existing, readable file (:func:`input_file_problem`)."""
    return _checked(input_file_problem(text), text)


def scenario_arg(text: str) -> str:
    """``type=``: a scenario NAME (one of plant/scenarios/) or FILE; an argument that
    :func:`looks_like_path` must be a readable file."""
    return _checked(input_file_problem(text) if looks_like_path(text) else None, text)


def writable_file(text: str) -> str:
    """``type=``: a file that can be written, in a folder that exists
    (:func:`output_file_problem`; nothing is made while the options are parsed)."""
    return _checked(output_file_problem(text, make=False), text)
