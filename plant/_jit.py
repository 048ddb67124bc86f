"""Where numba keeps its compiled cache, keyed by the source of the compiled code.

numba invalidates a cached function when its own file changes, but not when a constant it
reads from another module (the parameter-vector indices of plant/params.py) does. So the cache
lives in a folder named after a hash of every source file the compiled physics, control law and
estimator read; any change to them compiles afresh. Must run before numba is first imported.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def source_hash() -> str:
    """First 16 hex digits of the SHA-256 of every source file the compiled code reads."""
    root = Path(__file__).resolve().parent.parent
    files = sorted((root / "plant").rglob("*.py")) + [
        root / "controller" / name
        for name in ("law.py", "estimator.py", "land_detector.py", "flight_computer.py")]
    h = hashlib.sha256()
    for f in files:
        try:
            h.update(f.read_bytes())
        except OSError:
            continue
    return h.hexdigest()[:16]


def configure_cache() -> None:
    """Point ``NUMBA_CACHE_DIR`` at the folder of the current sources (unless already set:
    a test or a user may choose another folder)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["NUMBA_CACHE_DIR"] = str(base / "saucer-hil" / f"numba-{source_hash()}")


def cache_dir() -> Path:
    """The folder numba keeps this process's compiled code in."""
    configure_cache()
    return Path(os.environ["NUMBA_CACHE_DIR"])


configure_cache()

if __name__ == "__main__":  # `python plant/_jit.py`: the cache folder (the Makefile's stamp)
    print(cache_dir())
