"""Post-flight report from a ``.tlog``: PNG plots in the manner of the paper's Figures 9-11 and
``summary.json``, scored by :func:`controller.metrics.attitude_summary` (the same function the
offline simulator uses, so the two summaries compare)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controller.metrics import attitude_summary
from ground_station.tlog import FlightSeries, load_series

PLOTS = ("roll.png", "pitch.png", "yaw.png", "attitude.png", "altitude.png", "actuators.png")


class ReportError(RuntimeError):
    """The log cannot be reported on (no ATTITUDE messages)."""


def summarize(series: FlightSeries, *, gust_time: float) -> dict:
    """:func:`attitude_summary` of a flight's attitude and actuators, settled against the
    commanded attitude (ATTITUDE_TARGET) when the log has it, and against the final value."""
    return attitude_summary(
        series.t,
        series.roll,
        series.pitch,
        series.yaw,
        gust_time=gust_time,
        actuators=series.actuators,
        **setpoints_of(series),
    )


def setpoints_of(series: FlightSeries) -> dict:
    """The ``setpoint_deg``/``setpoint_t`` arguments of :func:`attitude_summary` from the log's
    ATTITUDE_TARGET stream (none when the log has none)."""
    if not series.command_t.size:
        return {}
    return {"setpoint_deg": series.command, "setpoint_t": series.command_t}


def _attitude_axes(ax, series: FlightSeries, axis: int, gust_time: float) -> None:
    name = ("roll", "pitch", "yaw")[axis]
    ax.plot(series.t, (series.roll, series.pitch, series.yaw)[axis], lw=1.2, label=name)
    if series.command_t.size:
        ax.plot(
            series.command_t,
            series.command[:, axis],
            "--",
            lw=1.0,
            color="tab:red",
            label=f"{name} command",
        )
    ax.axvline(gust_time, color="grey", ls=":", lw=1.0, label=f"gust at {gust_time:g} s")
    ax.set_ylabel(f"{name} (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def _time_label(series: FlightSeries) -> str:
    return "time since FC boot (s)" if series.time_base == "boot" else "log time (s)"


def plot_report(series: FlightSeries, out_dir: Path, *, gust_time: float) -> list[Path]:
    """Write the report's PNGs (names in ``PLOTS``) to ``out_dir``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    titles = (
        "The roll attitude (cf. Fig. 9)",
        "The pitch attitude (cf. Fig. 10)",
        "The yaw attitude (cf. Fig. 11)",
    )
    for axis, fname in enumerate(PLOTS[:3]):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        _attitude_axes(ax, series, axis, gust_time)
        ax.set_title(titles[axis])
        ax.set_xlabel(_time_label(series))
        fig.tight_layout()
        paths.append(out_dir / fname)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for axis in range(3):
        _attitude_axes(axes[axis], series, axis, gust_time)
    axes[0].set_title("Attitude response (Figures 9-11)")
    axes[-1].set_xlabel(_time_label(series))
    fig.tight_layout()
    paths.append(out_dir / PLOTS[3])
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.5))
    if series.position_t.size:
        ax.plot(series.position_t, -series.position[:, 2], label="altitude (-z local)")
        ax.plot(series.position_t, series.position[:, 0], label="north", lw=0.8)
        ax.plot(series.position_t, series.position[:, 1], label="east", lw=0.8)
    if series.altitude_t.size:
        ax.plot(series.altitude_t, series.altitude, "--", label="relative altitude (global)")
    ax.axvline(gust_time, color="grey", ls=":", lw=1.0)
    ax.set_title("Altitude and position")
    ax.set_xlabel(_time_label(series))
    ax.set_ylabel("m")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / PLOTS[4])
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for col, name in enumerate(("throttle", "roll vane", "pitch vane", "yaw vane")):
        if series.actuator_t.size:
            ax.plot(series.actuator_t, series.actuator_raw[:, col], label=name, lw=1.0)
    ax.axvline(gust_time, color="grey", ls=":", lw=1.0)
    ax.set_ylim(-1.1, 1.1)
    ax.set_title("Throttle (0..1) and vane deflections (-1..1 of full)")
    ax.set_xlabel(_time_label(series))
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / PLOTS[5])
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def make_report(tlog: str | Path, out_dir: str | Path, *, gust_time: float = 20.0) -> dict:
    """Plot a flight and write ``summary.json`` to ``out_dir``; return the summary.

    The summary's ``attitude`` entry is :func:`summarize` of :func:`load_series` of the log.

    Raises
    ------
    ReportError
        If the log has no ATTITUDE message.
    """
    series = load_series(tlog)
    if series.t.size == 0:
        raise ReportError(f"{tlog}: no ATTITUDE messages, nothing to report")
    out = Path(out_dir)
    plots = plot_report(series, out, gust_time=gust_time)
    summary = {
        "source": str(tlog),
        "time_base": series.time_base,
        "messages": dict(sorted(series.messages.items())),
        "attitude": summarize(series, gust_time=gust_time),
        "plots": [p.name for p in plots],
    }
    if series.position_t.size:
        summary["max_altitude_m"] = float(np.max(-series.position[:, 2]))
    from plant.atomic_io import write_json_atomic

    json.dumps(summary, allow_nan=False)  # refuse NaN before anything is written
    write_json_atomic(out / "summary.json", summary)
    return summary
