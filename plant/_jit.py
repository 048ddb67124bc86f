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


def configure_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = Path(__file__).resolve().parent.parent
    files = sorted((root / "plant").rglob("*.py")) + [root / "controller" / "law.py",
                                                     root / "controller" / "estimator.py"]
    h = hashlib.sha256()
    for f in files:
        try:
            h.update(f.read_bytes())
        except OSError:
            continue
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["NUMBA_CACHE_DIR"] = str(base / "saucer-hil" / f"numba-{h.hexdigest()[:16]}")


configure_cache()
