"""Figures of merit of an attitude response to a gust, as in the paper's Figures 9-11.

Pure numpy, no MAVLink: the same function scores an offline run (``hil-sim``) and a flight
recorded by the ground station (``hil-gcs report``), so the two ``summary.json`` files compare.

Definitions (all angles in degrees, times in seconds):

- *pre-gust mean*: mean of each angle over the ``PRE_GUST_WINDOW_S`` seconds before the gust
  (circular mean for yaw); all samples before the gust if there are fewer.
- *peak deviation*: ``max |angle - pre-gust mean|`` over the samples at or after the gust (yaw
  differences wrapped to [-180, 180)).
- *final value*: mean of each angle over the last ``FINAL_WINDOW_S`` seconds of the record.
- *settling time*: from the gust to the first sample after which all three angles stay within
  ``settle_band_deg`` of their final values; 0 if they never leave the band, ``None`` if the
  last sample is still outside it.
- *steady-state error*: mean ``|angle - pre-gust mean|`` over the last ``FINAL_WINDOW_S`` s.
- *actuators*: an ``(N, 4)`` array in the saucer channel map, column 0 throttle (0..1),
  columns 1..3 roll, pitch and yaw vanes (-1..1 of full deflection). The peak vane deflection is
  ``max |vane|`` at or after the gust. An actuator is *saturated* where ``|vane| >=
  saturation_limit`` or ``throttle >= saturation_limit`` (idle throttle is not saturation);
  a run of saturated samples lasts from its first sample to the next unsaturated sample (or the
  last sample). NaN actuator samples (no reading yet) count as unsaturated.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

PRE_GUST_WINDOW_S = 5.0
FINAL_WINDOW_S = 5.0
AXES = ("roll", "pitch", "yaw")


def wrap_deg(angle_deg: ArrayLike) -> np.ndarray:
    """Wrap angles to [-180, 180) degrees."""
    a = np.asarray(angle_deg, dtype=float)
    return (a + 180.0) % 360.0 - 180.0


def _window_mask(t: np.ndarray, start: float, stop: float) -> np.ndarray:
    return (t >= start) & (t < stop)


def _mean(values: np.ndarray, *, circular: bool) -> float:
    if values.size == 0:
        return math.nan
    if circular:
        r = np.deg2rad(values)
        return float(np.rad2deg(np.arctan2(np.mean(np.sin(r)), np.mean(np.cos(r)))))
    return float(np.mean(values))


def _deviation(values: np.ndarray, ref: float, *, circular: bool) -> np.ndarray:
    d = values - ref
    return wrap_deg(d) if circular else d


def _none_if_nan(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _longest_run_s(t: np.ndarray, flags: np.ndarray) -> float:
    """Longest contiguous run of True in ``flags``: first True sample to the next False one."""
    longest = 0.0
    n = len(t)
    i = 0
    while i < n:
        if not flags[i]:
            i += 1
            continue
        j = i
        while j < n and flags[j]:
            j += 1
        end = t[j] if j < n else t[n - 1]
        longest = max(longest, float(end - t[i]))
        i = j
    return longest


def attitude_summary(
    t: ArrayLike,
    roll_deg: ArrayLike,
    pitch_deg: ArrayLike,
    yaw_deg: ArrayLike,
    *,
    gust_time: float,
    actuators: ArrayLike | None = None,
    saturation_limit: float = 0.999,
    settle_band_deg: float = 1.0,
) -> dict:
    """Score an attitude response to a gust at ``gust_time``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times in s, increasing.
    roll_deg, pitch_deg, yaw_deg : array_like, shape (N,)
        Euler angles in degrees.
    gust_time : float
        Time of the gust (s, same clock as ``t``); the paper's runs use 20 s.
    actuators : array_like, shape (N, 4), optional
        Throttle 0..1 and roll, pitch, yaw vanes -1..1, sampled at ``t``.
    saturation_limit : float
        Normalized command at or beyond which an actuator counts as saturated.
    settle_band_deg : float
        Half-width of the settling band around each angle's final value (deg).

    Returns
    -------
    dict
        JSON-ready figures (floats, bools, ``None`` where undefined): ``peak_roll_dev_deg``,
        ``peak_pitch_dev_deg``, ``peak_yaw_dev_deg``, ``settling_time_s``,
        ``ss_error_roll_deg``, ``ss_error_pitch_deg``, ``ss_error_yaw_deg``,
        ``peak_vane_deflection``, ``saturated``, ``longest_saturation_s``, and the inputs that
        define them (``gust_time_s``, ``settle_band_deg``, ``saturation_limit``,
        ``pre_gust_mean_*_deg``, ``final_*_deg``, ``duration_s``, ``samples``).

    Raises
    ------
    ValueError
        If the arrays differ in length, are empty, or ``actuators`` is not (N, 4).

    Examples
    --------
    >>> t = np.arange(0, 40, 0.01)
    >>> roll = np.where(t >= 20, 5 * np.exp(-(t - 20)), 0.0)
    >>> s = attitude_summary(t, roll, 0 * t, 0 * t, gust_time=20)
    >>> round(s["peak_roll_dev_deg"], 3), round(s["settling_time_s"], 2)
    (5.0, 1.61)
    """
    t = np.asarray(t, dtype=float)
    series = {
        "roll": np.asarray(roll_deg, dtype=float),
        "pitch": np.asarray(pitch_deg, dtype=float),
        "yaw": np.asarray(yaw_deg, dtype=float),
    }
    n = t.shape[0]
    if n == 0:
        raise ValueError("attitude_summary needs at least one sample")
    for name, values in series.items():
        if values.shape != t.shape:
            raise ValueError(f"{name} has shape {values.shape}, t has {t.shape}")

    t_end = float(t[-1])
    pre = _window_mask(t, gust_time - PRE_GUST_WINDOW_S, gust_time)
    if not pre.any():
        pre = t < gust_time
    after = t >= gust_time
    final = t >= t_end - FINAL_WINDOW_S

    out: dict = {
        "gust_time_s": float(gust_time),
        "settle_band_deg": float(settle_band_deg),
        "saturation_limit": float(saturation_limit),
        "duration_s": float(t_end - t[0]),
        "samples": int(n),
    }
    outside_any = np.zeros(n, dtype=bool)
    for name, values in series.items():
        circular = name == "yaw"
        ref = _mean(values[pre], circular=circular)
        final_value = _mean(values[final], circular=circular)
        out[f"pre_gust_mean_{name}_deg"] = _none_if_nan(ref)
        out[f"final_{name}_deg"] = _none_if_nan(final_value)
        if math.isfinite(ref) and after.any():
            peak = float(np.max(np.abs(_deviation(values[after], ref, circular=circular))))
        else:
            peak = math.nan
        out[f"peak_{name}_dev_deg"] = _none_if_nan(peak)
        if math.isfinite(ref):
            ss = float(np.mean(np.abs(_deviation(values[final], ref, circular=circular))))
        else:
            ss = math.nan
        out[f"ss_error_{name}_deg"] = _none_if_nan(ss)
        outside_any |= np.abs(_deviation(values, final_value, circular=circular)) > settle_band_deg

    idx_after = np.flatnonzero(after)
    if idx_after.size == 0:
        settling = None
    else:
        outside_after = outside_any[idx_after]
        if not outside_after.any():
            settling = 0.0
        else:
            last_out = idx_after[np.flatnonzero(outside_after)[-1]]
            settling = None if last_out == n - 1 else float(t[last_out + 1] - gust_time)
    out["settling_time_s"] = settling

    if actuators is None:
        out["peak_vane_deflection"] = None
        out["saturated"] = False
        out["longest_saturation_s"] = 0.0
        return out
    u = np.asarray(actuators, dtype=float)
    if u.ndim != 2 or u.shape != (n, 4):
        raise ValueError(f"actuators must have shape ({n}, 4), got {u.shape}")
    vanes = np.abs(u[:, 1:4])
    with np.errstate(invalid="ignore"):
        vanes_after = vanes[after]
        finite_after = vanes_after[np.isfinite(vanes_after)]
        out["peak_vane_deflection"] = float(np.max(finite_after)) if finite_after.size else None
        sat = (np.nan_to_num(vanes, nan=0.0) >= saturation_limit).any(axis=1)
        sat |= np.nan_to_num(u[:, 0], nan=0.0) >= saturation_limit
    out["saturated"] = bool(sat.any())
    out["longest_saturation_s"] = _longest_run_s(t, sat)
    return out
