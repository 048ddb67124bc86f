"""Factories that ``hil-fc`` loads by name (``--law controller.loader:make_law``): the project's
flight control law from a gains file, designed now when the file does not exist; hil-fc flies it
inside its flight computer (controller/flight_computer.py)."""

from __future__ import annotations

from controller.law import FlightControlLaw


def make_law(gains_path: str | None = None, kind: str | None = None) -> FlightControlLaw:
    """The project's flight control law for ``hil-fc`` from a gains file.

    ``gains_path`` defaults to ``$SAUCER_GAINS`` or ``saucer_gains.json``; when the file does not
    exist the design is run now (as ``hil-design`` would) and written there. ``kind`` is
    ``"h2hinf"`` (default, or ``$SAUCER_CONTROLLER``) or ``"pid"``.
    """
    import os
    from pathlib import Path

    from controller.design import (
        design_attitude,
        gains_document,
        load_gains,
    )
    from controller.design import make_law as law_from_doc
    from plant.atomic_io import write_json_atomic
    from plant.params import load_params

    path = Path(gains_path or os.environ.get("SAUCER_GAINS", "saucer_gains.json"))
    kind = kind or os.environ.get("SAUCER_CONTROLLER", "h2hinf")
    if path.exists():
        doc = load_gains(path)
    else:
        params = load_params()
        doc = gains_document(design_attitude(params), params)
        write_json_atomic(path, doc)
    return law_from_doc(doc, kind)
