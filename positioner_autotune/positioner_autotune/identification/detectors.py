"""The detectors of the paper's Rule 2 as pure functions of readings: noise, motion, onset, rest,
end stop, and the chamber pressure's rise and fall on charge (see docs/algorithm.md)."""

from __future__ import annotations

import math

import numpy as np

from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.fits import known_line, line


def noise_std(x: np.ndarray) -> float:
    """Noise std from first differences (robust MAD): blind to a smooth trend across the window."""
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def motion_threshold_mm(cfg: IdentificationConfig, noise_mm: float) -> float:
    """How far the stem must leave its reference to count as moved, given the noise std."""
    return max(cfg.min_motion_mm, cfg.motion_noise_factor * max(noise_mm, cfg.resolution_mm))


def onset_s(
    t: np.ndarray, x: np.ndarray, ref_mm: float, band_mm: float, default_s: float
) -> float:
    """When a motion away from ``ref_mm`` began: the last reading within ``band_mm`` of it
    (``default_s`` if none is)."""
    near = np.flatnonzero(np.abs(x - ref_mm) <= band_mm)
    return float(t[near[-1]]) if len(near) else default_s


def still(t: np.ndarray, x: np.ndarray, threshold_mm: float) -> bool:
    """The line fitted to the readings moves no more than ``threshold_mm`` across them."""
    return abs(line(t, x)[0]) * (t[-1] - t[0]) <= threshold_mm


def rest_mm(
    t: np.ndarray,
    x: np.ndarray,
    p_kpa: np.ndarray | None,
    window_s: float,
    filter_samples: int,
    noise_mm: float,
    cfg: IdentificationConfig,
) -> float | None:
    """Travel where the stem rests over the readings ``t``, ``x`` of the last ``window_s``, or None
    while it moves; ``noise_mm`` is their own noise estimate.

    A line fitted over the window must move less than settle_noise_factor noise std across it, and
    the travel smoothed over ``filter_samples`` must stay near that line everywhere (a line also
    fits a dip-and-return or a motion just starting at the window's end). With ``p_kpa`` (a stem
    that has not moved), the chamber pressure must have settled too.
    """
    slope, t_mean, x_mean = line(t, x)
    if abs(slope) * (t[-1] - t[0]) > max(cfg.settle_noise_factor * noise_mm, cfg.resolution_mm):
        return None
    k = filter_samples
    smoothed = np.convolve(x, np.full(k, 1.0 / k), mode='valid')
    fitted = x_mean + slope * (t[k - 1 :] - t_mean)
    if np.max(np.abs(smoothed - fitted)) > 0.5 * motion_threshold_mm(cfg, noise_mm):
        return None
    if p_kpa is not None:
        pressure = known_line(t, p_kpa, 2)
        if pressure is not None and abs(pressure[0]) * window_s > cfg.pressure_settled_kpa:
            return None
    return float(x_mean + slope * (t[-1] - t_mean))


def at_end_stop(
    x: np.ndarray, p_kpa: np.ndarray, start: int, onset: int, threshold_mm: float
) -> bool:
    """The stem stands at its end stop: still since reading ``start`` while the pressure rose
    enough to carry it ``threshold_mm`` further along the bench line it showed from reading
    ``onset`` (its motion's onset) to ``start``.

    A stem still on its spring follows the chamber pressure by that line; a stem creeping toward a
    balance near the supply moves with the pressure and is not at its stop.
    """
    if not (
        start > onset
        and math.isfinite(p_kpa[start])
        and math.isfinite(p_kpa[onset])
        and math.isfinite(p_kpa[-1])
    ):
        return False
    bench_mm_per_kpa = (
        (x[start] - x[onset]) / (p_kpa[start] - p_kpa[onset])
        if p_kpa[start] > p_kpa[onset]
        else 0.0
    )
    return abs(bench_mm_per_kpa) * (p_kpa[-1] - p_kpa[start]) > threshold_mm


def pressure_never_rose(
    entry_kpa: float | None, max_kpa: float, cfg: IdentificationConfig
) -> bool:
    """A charge from ``entry_kpa`` has not raised the chamber pressure by supply_rise_kpa (False
    without the pressure)."""
    return entry_kpa is not None and max_kpa < entry_kpa + cfg.supply_rise_kpa


def supply_fell(
    entry_kpa: float, max_kpa: float, now_kpa: float, cfg: IdentificationConfig
) -> bool:
    """A charge's pressure rose from ``entry_kpa`` to ``max_kpa``, then fell back to ``now_kpa`` by
    over half its rise (and supply_rise_kpa).

    Asked only once a charge has failed, to name its cause: a supply lost after the charge began
    stops the stem as a stuck stem or a small range would, but only then does the pressure fall
    while charging (a healthy charge dips below its peak by noise and stick-slip only, < 3 kPa).
    """
    return max_kpa - now_kpa > max(cfg.supply_rise_kpa, 0.5 * (max_kpa - entry_kpa))


def largest_gap(t: np.ndarray) -> tuple[int, float]:
    """Index and length of the longest interval between successive readings ``t`` (two or more)."""
    gaps = np.diff(t)
    worst = int(np.argmax(gaps))
    return worst, gaps[worst]
