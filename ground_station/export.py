"""Export a run's time series for analysis elsewhere: MATLAB ``.mat`` and a tidy CSV table.

Both kinds of run folder are read into one shape, :class:`TimeSeries` (a time vector ``t`` in
s, named signals on it, a unit per signal):

- a ``hil-sim`` folder: ``timeseries_<controller>.csv``, header ``name [unit],...`` (the
  columns of :data:`sim.offline.COLUMNS`, units :data:`sim.offline.UNITS`);
- a HIL or demo folder: ``flight.tlog`` (or its only ``.tlog``), through
  :func:`ground_station.tlog.load_series`: ``t`` the ATTITUDE times, ``roll_deg``,
  ``pitch_deg``, ``yaw_deg``; and, where the log has them, held (zero-order) at ``t`` from
  their own messages: ``throttle``, ``roll_vane``, ``pitch_vane``, ``yaw_vane`` (normalized,
  unit ``1``), ``roll_sp_deg``, ``pitch_sp_deg``, ``yaw_sp_deg`` (ATTITUDE_TARGET),
  ``pn``, ``pe``, ``pd`` (LOCAL_POSITION_NED, m) and ``altitude`` (GLOBAL_POSITION_INT, m).

The names are those of ``hil-sim`` wherever the signal is the same, so a HIL and an offline run
of one scenario load into MATLAB alike.

``.mat`` (:func:`write_mat`): one variable per signal (column vectors), ``t``, ``units`` (a
struct: signal name -> unit string, ``t`` included) and ``info`` (a struct of strings: run id,
kind, controller, scenario, source file, time base). Tidy CSV (:func:`write_tidy_csv`): columns
``time`` (s), ``signal``, ``value``, ``unit``, one row per signal and sample (an empty ``value``
where the signal has no reading yet).
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant.atomic_io import atomic_file

_HEADER_CELL = re.compile(r"^\s*(.*?)\s*\[(.*)\]\s*$")
_MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")


class ExportError(RuntimeError):
    """A run folder has no readable time series, or the export cannot be written."""


@dataclass
class TimeSeries:
    """Signals of one flight on one time vector ``t`` (s); ``units[name]`` for each signal."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    source: Path
    controller: str = ""
    time_base: str = "simulation"
    info: dict[str, str] = field(default_factory=dict)


def folder_controllers(folder: str | os.PathLike) -> list[str]:
    """The controllers of a ``hil-sim`` folder (its ``timeseries_<controller>.csv`` files)."""
    return sorted(p.stem.removeprefix("timeseries_")
                  for p in Path(folder).glob("timeseries_*.csv"))


def read_timeseries_csv(path: str | os.PathLike) -> TimeSeries:
    """A ``hil-sim`` time-series table (header ``t [s],roll_deg [deg],...``).

    Raises
    ------
    ExportError
        If the file is missing, or its header or numbers cannot be read.
    """
    path = Path(path)
    try:
        with open(path) as fh:
            header = fh.readline().strip()
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise ExportError(f"cannot read time series {path}: {exc}") from exc
    names, units = [], []
    for cell in header.split(","):
        m = _HEADER_CELL.match(cell)
        names.append(m.group(1) if m else cell.strip())
        units.append(m.group(2) if m else "")
    if not names or names[0] != "t":
        raise ExportError(f"{path}: first column is {names[:1]}, expected 't [s]'")
    if data.size and data.shape[1] != len(names):
        raise ExportError(f"{path}: {data.shape[1]} columns of numbers, {len(names)} names")
    if not data.size:
        data = np.empty((0, len(names)))
    return TimeSeries(
        t=data[:, 0].copy(),
        signals={n: data[:, i].copy() for i, n in enumerate(names) if i},
        units={n: u for i, (n, u) in enumerate(zip(names, units, strict=True)) if i},
        source=path,
        controller=path.stem.removeprefix("timeseries_"),
    )


def _hold(t: np.ndarray, t_src: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Zero-order hold of ``values`` (rows at ``t_src``) at times ``t`` (NaN before the first)."""
    out = np.full((t.shape[0], values.shape[1]), np.nan)
    ok_src = np.isfinite(t_src)
    t_src, values = t_src[ok_src], values[ok_src]
    if t_src.size == 0 or t.size == 0:
        return out
    order = np.argsort(t_src, kind="stable")
    t_src, values = t_src[order], values[order]
    idx = np.searchsorted(t_src, t, side="right") - 1
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def read_tlog(path: str | os.PathLike) -> TimeSeries:
    """The attitude, actuators, commands and position of a ``.tlog`` on its ATTITUDE times.

    Raises
    ------
    ExportError
        If the file cannot be read or holds no ATTITUDE message.
    """
    from ground_station.tlog import load_series

    path = Path(path)
    try:
        s = load_series(path)
    except OSError as exc:
        raise ExportError(f"cannot read {path}: {exc}") from exc
    if s.t.size == 0:
        raise ExportError(f"{path}: no ATTITUDE messages, no time series")
    signals = {"roll_deg": s.roll, "pitch_deg": s.pitch, "yaw_deg": s.yaw}
    units = {"roll_deg": "deg", "pitch_deg": "deg", "yaw_deg": "deg"}
    groups = (
        (("roll_sp_deg", "pitch_sp_deg", "yaw_sp_deg"), "deg", s.command_t, s.command),
        (("throttle", "roll_vane", "pitch_vane", "yaw_vane"), "1", s.actuator_t,
         s.actuator_raw),
        (("pn", "pe", "pd"), "m", s.position_t, s.position),
        (("altitude",), "m", s.altitude_t, s.altitude.reshape(-1, 1)),
    )
    for names, unit, t_src, values in groups:
        if t_src.size == 0:
            continue
        held = _hold(s.t, t_src, values.reshape(len(t_src), len(names)))
        for i, n in enumerate(names):
            signals[n] = held[:, i]
            units[n] = unit
    return TimeSeries(t=s.t, signals=signals, units=units, source=path,
                      time_base="FC boot" if s.time_base == "boot" else "log")


def load_timeseries(folder: str | os.PathLike, controller: str | None = None) -> TimeSeries:
    """The time series of a run folder: ``timeseries_<controller>.csv`` of a ``hil-sim``
    folder (``controller`` may be omitted if there is only one), else its ``flight.tlog`` (or
    its only ``.tlog``).

    Raises
    ------
    ExportError
        If the folder has no time series, or ``controller`` is needed or unknown.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ExportError(f"run folder {folder} does not exist")
    sims = folder_controllers(folder)
    if sims:
        if not controller:
            if len(sims) > 1:
                raise ExportError(
                    f"{folder} holds the time series of {', '.join(sims)}: name one "
                    f"(RUN:{sims[0]})"
                )
            controller = sims[0]
        if controller not in sims:
            raise ExportError(f"{folder} has no timeseries_{controller}.csv "
                              f"(controllers: {', '.join(sims)})")
        return read_timeseries_csv(folder / f"timeseries_{controller}.csv")
    tlog = folder / "flight.tlog"
    if not tlog.is_file():
        logs = sorted(folder.glob("*.tlog"))
        if len(logs) != 1:
            raise ExportError(
                f"{folder} has no time series (no timeseries_*.csv, no flight.tlog"
                + (f"; several .tlog: {', '.join(p.name for p in logs)})" if logs else ")")
            )
        tlog = logs[0]
    ts = read_tlog(tlog)
    ts.controller = controller or ""
    return ts


def _matlab_name(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not base or not base[0].isalpha():
        base = "s_" + base
    base = base[:63]
    out, i = base, 1
    while out in taken:
        suffix = f"_{i}"
        out, i = base[: 63 - len(suffix)] + suffix, i + 1
    return out


def write_mat(ts: TimeSeries, path: str | os.PathLike) -> Path:
    """Write ``ts`` as a MATLAB (v5) ``.mat`` file: ``t``, one variable per signal,
    ``units`` and ``info`` structs; return the path.

    A signal name that is not a MATLAB identifier is changed to one (``units`` is keyed by
    the written names).
    """
    from scipy.io import savemat

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    taken = {"t", "units", "info"}
    variables: dict[str, object] = {"t": np.asarray(ts.t, dtype=float).reshape(-1, 1)}
    units = {"t": "s"}
    for name, values in ts.signals.items():
        var = name if _MATLAB_NAME.match(name) and name not in taken else \
            _matlab_name(name, taken)
        taken.add(var)
        variables[var] = np.asarray(values, dtype=float).reshape(-1, 1)
        units[var] = ts.units.get(name, "")
    info = {"source": str(ts.source), "controller": ts.controller, "time_base": ts.time_base,
            **{k: "" if v is None else str(v) for k, v in ts.info.items()}}
    variables["units"] = units
    variables["info"] = {_matlab_name(k, set()): v for k, v in info.items()}
    try:
        with atomic_file(path, "wb") as fh:
            savemat(fh, variables, do_compression=True, oned_as="column")
    except OSError as exc:
        raise ExportError(f"cannot write {path}: {exc}") from exc
    return path


def write_tidy_csv(ts: TimeSeries, path: str | os.PathLike) -> Path:
    """Write ``ts`` as a tidy (long) CSV: ``time,signal,value,unit``, the samples of one
    signal after another; return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    times = [f"{x:.9g}" for x in np.asarray(ts.t, dtype=float)]
    try:
        with atomic_file(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time", "signal", "value", "unit"])
            for name, values in ts.signals.items():
                unit = ts.units.get(name, "")
                w.writerows(
                    (tt, name, f"{v:.9g}" if np.isfinite(v) else "", unit)
                    for tt, v in zip(times, np.asarray(values, dtype=float), strict=True)
                )
    except OSError as exc:
        raise ExportError(f"cannot write {path}: {exc}") from exc
    return path


def default_export_path(ts: TimeSeries, suffix: str) -> Path:
    """Beside the source in the run folder: ``timeseries_<controller>.mat`` of a hil-sim
    table, ``flight.mat`` of a ``flight.tlog``; the CSV ends ``_tidy.csv``."""
    stem = ts.source.stem
    return ts.source.with_name(stem + (".mat" if suffix == ".mat" else "_tidy.csv"))
