"""Options and files of ``hil-plant`` and ``hil-fc``, checked before the run starts.

Every bad value, file, folder or permission becomes one line on stderr naming the option and
what is wrong, and exit status 2 (:class:`OneLineParser`; the ``type=`` validators below).
The run files (``--stats``) are written atomically (:func:`write_json_atomic`): a temporary
file in the same folder, then a rename, so a reader never sees half a file.

Light on purpose: imported before the links open, so nothing here imports numba.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, NoReturn

__all__ = [
    "OneLineParser",
    "check_readable",
    "factory_spec",
    "non_negative_int",
    "positive_int",
    "positive_seconds",
    "readable_file",
    "scenario_arg",
    "sysid",
    "writable_file",
    "write_json_atomic",
]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: problem (see --help)``), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


def positive_seconds(text: str) -> float:
    """A duration or period in seconds: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of seconds > 0")
    return value


def _int(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def positive_int(text: str) -> int:
    """A whole number > 0 (a baud rate)."""
    value = _int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def non_negative_int(text: str) -> int:
    """A whole number in 0 .. 2**63 - 1 (a random seed, as numpy takes one)."""
    value = _int(text)
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"{text!r}: must be 0 .. 2**63-1")
    return value


def sysid(text: str) -> int:
    """A MAVLink system id, 1..255."""
    value = _int(text)
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"{text!r}: a system id is 1..255")
    return value


def check_readable(path: Path, what: str) -> None:
    """Raise ArgumentTypeError naming ``what`` unless ``path`` is a readable regular file."""
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{what} {str(path)!r} does not exist")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{what} {str(path)!r} is a folder, not a file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{what} {str(path)!r} is not readable (permissions)")


def readable_file(text: str) -> str:
    """An existing, readable regular file."""
    check_readable(Path(text), "file")
    return text


def scenario_arg(text: str) -> str:
    """A scenario name (one of plant/scenarios/) or the path of a readable TOML file: an
    argument that names an existing path, or looks like one, must be a readable file."""
    path = Path(text)
    if path.exists() or "/" in text or text.endswith(".toml"):
        check_readable(path, "scenario")
    return text


def writable_file(text: str) -> str:
    """A file that can be written: not a folder, in an existing folder that is writable, and
    writable itself if it exists."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: folder {str(folder)!r} does not exist")
    if path.exists() and not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"{text!r} is not writable (permissions)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text!r}: folder {str(folder)!r} is not writable")
    return text


def factory_spec(text: str) -> str:
    """``MODULE:CALLABLE`` (imported later, with the kernels)."""
    module, sep, attr = text.partition(":")
    if not sep or not module or not attr or not all(
            part.isidentifier() for part in (*module.split("."), attr)):
        raise argparse.ArgumentTypeError(f"{text!r}: expected MODULE:CALLABLE")
    return text


def write_json_atomic(path: str | os.PathLike, doc: Any) -> None:
    """Write ``doc`` as JSON so that a crash or a signal never leaves half a file: a temporary
    file in the same folder, flushed to disk, then renamed over ``path``.

    (``controller.design.write_json_atomic`` does the same for gains files; this one imports
    nothing heavy, so a process can write its stats while its kernels are still loading.)
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh, indent=2, default=_jsonable)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _jsonable(value: Any) -> Any:
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if tolist is not None:
        return tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
