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
  ``settle_band_deg`` of their reference; 0 if they never leave the band, ``None`` if the last
  sample is still outside it. Two references, both reported: the *setpoint* the vehicle is
  commanded to hold at each sample (``settling_time_to_setpoint_s``, when setpoints are given:
  the attitude loop's settling, whatever lean the outer loops command), and each angle's
  *final value* (``settling_time_to_final_s``: the attitude the flight ends in, e.g. the lean
  into the wind after a gust). ``settling_time_s`` is the first when setpoints are given, else
  the second; ``settling_reference`` says which. A hover that holds its new lean is settled on
  both.
- *tracking error*: ``max |angle - setpoint|`` at or after the gust, per axis (with setpoints).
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


def _settling(t: np.ndarray, after: np.ndarray, outside: np.ndarray,
              gust_time: float) -> float | None:
    """Time from the gust to the first sample after which no sample is ``outside``."""
    idx_after = np.flatnonzero(after)
    if idx_after.size == 0:
        return None
    outside_after = outside[idx_after]
    if not outside_after.any():
        return 0.0
    last_out = idx_after[np.flatnonzero(outside_after)[-1]]
    return None if last_out == len(t) - 1 else float(t[last_out + 1] - gust_time)


def _setpoints_at(t: np.ndarray, setpoint_deg: ArrayLike,
                  setpoint_t: ArrayLike | None) -> np.ndarray:
    """Setpoints (N, 3) at the times ``t``: as given, or held from their own sample times."""
    sp = np.asarray(setpoint_deg, dtype=float)
    if setpoint_t is None:
        if sp.shape != (t.shape[0], 3):
            raise ValueError(f"setpoint_deg must have shape ({t.shape[0]}, 3), got {sp.shape}")
        return sp
    ts = np.asarray(setpoint_t, dtype=float)
    if sp.ndim != 2 or sp.shape[1] != 3 or ts.shape != (sp.shape[0],):
        raise ValueError(f"setpoint_deg must have shape ({ts.shape[0]}, 3) to match "
                         f"setpoint_t, got {sp.shape}")
    if ts.size > 1 and np.any(np.diff(ts) < 0):
        raise ValueError("setpoint_t must be increasing")
    k = np.searchsorted(ts, t, side="right") - 1
    held = np.full((t.shape[0], 3), np.nan)
    ok = k >= 0
    held[ok] = sp[k[ok]]
    return held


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
    setpoint_deg: ArrayLike | None = None,
    setpoint_t: ArrayLike | None = None,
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
        Half-width of the settling band around each angle's reference (deg).
    setpoint_deg : array_like, shape (N, 3) or (M, 3), optional
        Roll, pitch and yaw setpoints (deg) sampled at ``t``, or at ``setpoint_t`` when given
        (then held from each setpoint sample to the next, as a flight controller holds it; NaN
        before the first). A NaN setpoint counts as outside the band.
    setpoint_t : array_like, shape (M,), optional
        Times of the setpoint samples (s, the clock of ``t``, increasing).

    Returns
    -------
    dict
        JSON-ready figures (floats, bools, ``None`` where undefined): ``peak_roll_dev_deg``,
        ``peak_pitch_dev_deg``, ``peak_yaw_dev_deg``, ``settling_time_s``,
        ``settling_time_to_setpoint_s``, ``settling_time_to_final_s``, ``settling_reference``,
        ``peak_{roll,pitch,yaw}_tracking_error_deg`` (``None`` without setpoints),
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

    to_final = _settling(t, after, outside_any, gust_time)
    to_setpoint = None
    if setpoint_deg is not None:
        sp = _setpoints_at(t, setpoint_deg, setpoint_t)
        outside_sp = np.zeros(n, dtype=bool)
        for j, (name, values) in enumerate(series.items()):
            err = np.abs(_deviation(values, sp[:, j], circular=name == "yaw"))
            with np.errstate(invalid="ignore"):
                outside_sp |= ~(err <= settle_band_deg)
                track = err[after]
                track = track[np.isfinite(track)]
            out[f"peak_{name}_tracking_error_deg"] = float(np.max(track)) if track.size else None
        to_setpoint = _settling(t, after, outside_sp, gust_time)
    else:
        for name in series:
            out[f"peak_{name}_tracking_error_deg"] = None
    out["settling_time_to_setpoint_s"] = to_setpoint
    out["settling_time_to_final_s"] = to_final
    with_sp = setpoint_deg is not None
    out["settling_reference"] = "setpoint" if with_sp else "final value"
    out["settling_time_s"] = to_setpoint if with_sp else to_final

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


def position_summary(
    t: ArrayLike,
    pos_ned: ArrayLike,
    hold_ned: ArrayLike,
    *,
    gust_time: float,
    band_m: float = 0.3,
    until: float | None = None,
) -> dict:
    """Position hold through a gust: how far from its hold point the vehicle went and when it
    was back.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times (s), increasing.
    pos_ned : array_like, shape (N, 3)
        Position NED (m).
    hold_ned : array_like, shape (3,) or (N, 3)
        The hold point (m), fixed or per sample.
    gust_time : float
        Time of the gust (s).
    band_m : float
        Radius of the return band about the hold point (m, horizontal and vertical together).
    until : float, optional
        End of the hold (s; e.g. the land command): later samples are not scored.

    Returns
    -------
    dict
        ``max_position_error_m`` (at or after the gust), ``final_position_error_m`` (last
        scored sample), ``position_return_time_s`` (from the gust to the first sample after
        which the error stays within ``band_m``; 0 if it never leaves, ``None`` if the last
        scored sample is outside) and ``position_band_m``; ``None`` figures without samples
        after the gust.
    """
    t = np.asarray(t, dtype=float)
    pos = np.asarray(pos_ned, dtype=float)
    hold = np.asarray(hold_ned, dtype=float)
    if pos.shape != (t.shape[0], 3):
        raise ValueError(f"pos_ned must have shape ({t.shape[0]}, 3), got {pos.shape}")
    if hold.shape not in ((3,), pos.shape):
        raise ValueError(f"hold_ned must have shape (3,) or {pos.shape}, got {hold.shape}")
    keep = t < until if until is not None else np.ones(t.shape, dtype=bool)
    err = np.linalg.norm(pos - hold, axis=1)
    t, err = t[keep], err[keep]
    after = t >= gust_time
    out: dict = {"position_band_m": float(band_m), "max_position_error_m": None,
                 "final_position_error_m": None, "position_return_time_s": None}
    if not after.any():
        return out
    out["max_position_error_m"] = float(np.max(err[after]))
    out["final_position_error_m"] = float(err[-1])
    out["position_return_time_s"] = _settling(t, after, ~(err <= band_m), gust_time)
    return out
