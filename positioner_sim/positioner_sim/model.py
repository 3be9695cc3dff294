"""Physics of a single-action spring-diaphragm actuator driven by an I/P transducer, one or N at
once.

Inside the core pressures are absolute (Pa) and the stem position is the spring compression y (m)
from the spring's rest position, growing as the chamber is charged. The equations:

* I/P pilot + booster, a proportional 3/3 valve: the spool s follows the drive u with a first-order
  lag; past an overlap dead band d it opens supply->chamber (s > 0) or chamber->exhaust (s < 0)
  in proportion, opening = max(|s| - d, 0) / (1 - d).
* ISO 6358 mass flow through every path: qm = C rho0 p_up phi(r), r = p_down / p_up, with phi = 1
  when choked (r <= b), sqrt(1 - ((r - b) / (1 - b))^2) when subsonic, and linear in 1 - r above r
  = 0.999 (the laminar range of ISO 6358-1:2013) so the flow is smooth through dp = 0.
* Chamber, polytropic with V = V_dead + (V_swept / stroke) y:  dp/dt = n / V (R T0 qm_net - p
  dV/dt).
* Stem: m dv/dt = A (p - p_atm) - (F0 + k y) - c v - F_friction; the spring preload F0 and rate k
  come from the bench range (p_lo moves the stem off its rest, p_hi compresses it by the rated
  stroke). Friction is Karnopp-type stick-slip, solved implicitly (backward Euler with set-valued
  Coulomb friction, the static limit while at rest), so it sticks exactly and never chatters.
  Inelastic stops y_lo..y_hi of the assembly lie inside the rated stroke.

Sub-steps are semi-implicit Euler: spool (exact lag), pressure from the flows, velocity from the
new forces, then position. One set of equations, `_integrate`, runs either on Python floats (the
fast path of the single `ActuatorSim`) or on numpy arrays of shape (N,) (`ActuatorBatch`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from positioner_sim.errors import SimError

P_ATM_PA = 101_325.0
"""Atmosphere the gauge pressures refer to, and the exhaust pressure."""
T0_K = 293.15
"""ISO 8778 reference temperature; supply air and chamber are taken at it (polytropic model)."""
R_AIR_J_KG_K = 287.05
RHO0_KG_M3 = 1.185
"""ISO 8778 reference density of ISO 6358 conductances (20 degC, 100 kPa, 65 % RH)."""
LAMINAR_RATIO = 0.999
"""ISO 6358-1:2013: above this pressure ratio the flow is linear in the pressure difference."""
DM3_S_BAR = 1e-3 / 1e5
"""One dm3/(s bar) in m3/(s Pa), the customary unit of sonic conductance."""
DEFAULT_SUBSTEP_S = 0.25e-3
"""Physics sub-step: a tenth of the 2.5 ms output period of the positioner."""
SENSOR_BITS = 12
ACTIONS = ('normal', 'reverse')


class DriveSource(IntEnum):
    """Who sets the I/P drive; same numbers as positioner_msgs/ActuatorState."""

    CONTROLLER = 0
    CHARGE = 1
    DISCHARGE = 2
    HOLD = 3
    FAIL_SAFE = 4
    """The I/P de-energised (its drive lost): both pilot stages vent, as a drive of -1
    (positioner_sim.fail_safe decides when)."""


@dataclass(frozen=True)
class ActuatorParams:
    """Geometry and calibration of one actuator assembly with its I/P transducer.

    Positions are spring compression from the spring's rest position; the reported travel is
    measured from the closed end of the rated stroke (charged end for 'normal' air-to-close,
    discharged end for 'reverse' air-to-open).
    """

    name: str
    stroke_mm: float
    area_cm2: float
    volume_dm3: float
    """Swept volume over the rated stroke (Table 1 'Vol.')."""
    supply_kpa: float
    """Nominal supply pressure, gauge."""
    bench_kpa: tuple[float, float]
    """Gauge pressures at which the stem leaves its rest and reaches the rated stroke."""
    action: str
    dead_volume_dm3: float
    """Chamber and tubing volume with the spring at rest."""
    charge_conductance_dm3_s_bar: float
    """ISO 6358 sonic conductance C of supply->chamber at full I/P opening."""
    charge_critical_ratio: float
    discharge_conductance_dm3_s_bar: float
    discharge_critical_ratio: float
    leak_conductance_dm3_s_bar: float
    """Permanent chamber->atmosphere leak; 0 for a tight assembly."""
    polytropic_exponent: float
    ip_lag_s: float
    ip_dead_band: float
    """Spool overlap as a fraction of the drive range."""
    hysteresis: float
    """Loop width of a slow sweep as a fraction of the real travel. The stem sticks between the
    sliding and the break-away band, so h is their mean: F_s + F_c = h k (y_hi - y_lo)."""
    stiction_ratio: float
    """Break-away over Coulomb (sliding) friction."""
    moving_mass_kg: float
    damping_n_s_per_m: float
    stop_discharged_mm: float
    """Spring compression at the stop the spring pushes the stem against."""
    stop_charged_mm: float
    """Spring compression at the stop the charged chamber pushes the stem against."""
    sensor_span_mm: float
    """Full scale of the 12-bit travel ADC (from 0 mm)."""
    travel_noise_mm: float
    pressure_noise_kpa: float

    def __post_init__(self) -> None:
        # A bench range from YAML or JSON arrives as a list; keep the record hashable.
        object.__setattr__(self, 'bench_kpa', tuple(float(v) for v in self.bench_kpa))

    def validate(self) -> None:
        """Raise SimError naming every value that makes the assembly unphysical."""
        problems = [
            f'{f.name}={getattr(self, f.name)!r} must be > 0'
            for f in fields(self)
            if f.name in _POSITIVE and not getattr(self, f.name) > 0
        ]
        problems += [
            f'{f.name}={getattr(self, f.name)!r} must be >= 0'
            for f in fields(self)
            if f.name in _NON_NEGATIVE and not getattr(self, f.name) >= 0
        ]
        if len(self.bench_kpa) != 2 or not 0 <= self.bench_kpa[0] < self.bench_kpa[1]:
            problems.append(f'bench_kpa={self.bench_kpa!r} must be (low, high), 0 <= low < high')
        if self.action not in ACTIONS:
            problems.append(f'action={self.action!r} must be one of {ACTIONS}')
        if not 0 < self.charge_critical_ratio < 1 or not 0 < self.discharge_critical_ratio < 1:
            problems.append(
                f'critical ratios b=({self.charge_critical_ratio!r}, '
                f'{self.discharge_critical_ratio!r}) must lie in (0, 1)'
            )
        if not 1 <= self.polytropic_exponent <= 1.4:
            problems.append(
                f'polytropic_exponent={self.polytropic_exponent!r} must lie in [1, 1.4]'
            )
        if not 0 <= self.ip_dead_band < 0.5:
            problems.append(f'ip_dead_band={self.ip_dead_band!r} must lie in [0, 0.5)')
        if not 0 <= self.hysteresis <= 0.1:
            problems.append(f'hysteresis={self.hysteresis!r} must lie in [0, 0.1] of the travel')
        if not self.stiction_ratio >= 1:
            problems.append(f'stiction_ratio={self.stiction_ratio!r} must be >= 1')
        if not 0 <= self.stop_discharged_mm < self.stop_charged_mm <= self.stroke_mm:
            problems.append(
                f'stops {self.stop_discharged_mm!r}..{self.stop_charged_mm!r} mm must '
                f'satisfy 0 <= discharged < charged <= stroke_mm={self.stroke_mm!r}'
            )
        if not self.sensor_span_mm >= self.stroke_mm:
            problems.append(
                f'sensor_span_mm={self.sensor_span_mm!r} must cover stroke_mm={self.stroke_mm!r}'
            )
        if not problems:
            # The charged stop must be reachable: supply force beats spring and break-away
            # friction.
            lo_kpa, hi_kpa = self.bench_kpa
            span_kpa = (hi_kpa - lo_kpa) / self.stroke_mm
            static_mm = (
                self.hysteresis
                * self.stiction_ratio
                / (1 + self.stiction_ratio)
                * (self.stop_charged_mm - self.stop_discharged_mm)
            )
            need_kpa = lo_kpa + span_kpa * (self.stop_charged_mm + static_mm)
            if self.supply_kpa <= need_kpa:
                problems.append(
                    f'supply_kpa={self.supply_kpa!r} cannot push the stem to its '
                    f'charged stop at {self.stop_charged_mm!r} mm (needs > '
                    f'{need_kpa:.1f} kPa with bench_kpa={self.bench_kpa!r})'
                )
        if problems:
            raise SimError(f'actuator {self.name!r}: ' + '; '.join(problems))


_POSITIVE = frozenset(
    {
        'stroke_mm',
        'area_cm2',
        'volume_dm3',
        'supply_kpa',
        'charge_conductance_dm3_s_bar',
        'discharge_conductance_dm3_s_bar',
        'ip_lag_s',
        'moving_mass_kg',
        'dead_volume_dm3',
    }
)
_NON_NEGATIVE = frozenset(
    {'leak_conductance_dm3_s_bar', 'damping_n_s_per_m', 'travel_noise_mm', 'pressure_noise_kpa'}
)

DEFAULT_CONDUCTANCE_DM3_S_BAR = (0.22, 0.16)
"""(charge, discharge) conductance of `params_from_geometry`: the geometric mean over the
calibrated presets, which show no trend with size (log-log slope ~0, printed by
tools/calibrate_presets.py), as befits one I/P transducer driving them all."""


def params_from_geometry(
    *,
    stroke_mm: float,
    area_cm2: float,
    volume_dm3: float,
    supply_kpa: float,
    bench_kpa: tuple[float, float] = (20.0, 100.0),
    action: str = 'normal',
    **overrides: Any,
) -> ActuatorParams:
    """An assembly of the given geometry with sensible defaults for everything else.

    Defaults scale with size the way real assemblies do (each one's reason beside it); any other
    ActuatorParams field may be given as an override.
    """
    charge_c, discharge_c = DEFAULT_CONDUCTANCE_DM3_S_BAR
    values: dict[str, Any] = {
        'name': f'{area_cm2:g} cm2 x {stroke_mm:g} mm',
        'stroke_mm': stroke_mm,
        'area_cm2': area_cm2,
        'volume_dm3': volume_dm3,
        'supply_kpa': supply_kpa,
        'bench_kpa': bench_kpa,
        'action': action,
        # Case clearance under the diaphragm plate ~30 % of the swept volume, plus ~1 m of 4 mm
        # tube.
        'dead_volume_dm3': 0.3 * volume_dm3 + 0.015,
        # The same I/P booster for every size (the calibrated presets show no size trend).
        'charge_conductance_dm3_s_bar': charge_c,
        'discharge_conductance_dm3_s_bar': discharge_c,
        # Typical critical pressure ratio of spool valves and fittings.
        'charge_critical_ratio': 0.3,
        'discharge_critical_ratio': 0.3,
        'leak_conductance_dm3_s_bar': 0.0,  # a tight assembly
        # Between isothermal (1) and adiabatic (1.4): small chambers exchange heat quickly.
        'polytropic_exponent': 1.3,
        # Piezo pilot plus booster respond in ~10 ms; a 2 % spool overlap keeps the I/P tight at 0.
        'ip_lag_s': 0.01,
        'ip_dead_band': 0.02,
        # Packing and diaphragm friction of a healthy valve. Break-away 5 % above sliding: the slip
        # jump it gives stays within the +-0.1 % band on all ten presets, as it must for the
        # paper's assemblies to have met criterion (d) (Fig. 18: even with a 10 % hysteresis).
        'hysteresis': 0.02,
        'stiction_ratio': 1.05,
        # Stem, plate, plug and a share of the springs: grows with the diaphragm area.
        'moving_mass_kg': 0.3 + 120.0 * area_cm2 * 1e-4,
        'damping_n_s_per_m': 0.0,  # replaced below: damping ratio 0.6 on the validated spring
        # Travel limits of an assembly lie a little inside the rated stroke.
        'stop_discharged_mm': 0.03 * stroke_mm,
        'stop_charged_mm': 0.96 * stroke_mm,
        # The feedback lever spans a little more than the stroke; noise ~1 LSB of its 12 bits.
        'sensor_span_mm': 1.25 * stroke_mm,
        'travel_noise_mm': 3e-4 * stroke_mm,
        'pressure_noise_kpa': 0.2,  # 0.02 % of a 1 MPa gauge
    }
    unknown = sorted(set(overrides) - set(values))
    if unknown:
        raise SimError(f'unknown actuator parameters {unknown}; known: {sorted(values)}')
    values.update(overrides)
    params = ActuatorParams(**values)
    params.validate()
    if 'damping_n_s_per_m' in overrides:
        return params
    lo_kpa, hi_kpa = params.bench_kpa
    rate_n_m = params.area_cm2 * 1e-4 * (hi_kpa - lo_kpa) * 1e3 / (params.stroke_mm * 1e-3)
    return replace(params, damping_n_s_per_m=2 * 0.6 * math.sqrt(rate_n_m * params.moving_mass_kg))


MAX_BREAKAWAY_FACTOR = 10.0
"""The largest break-away multiplier a fault may set: far past any packing a valve would still move
with."""


@dataclass(frozen=True)
class Faults:
    """Faults injectable at run time; the defaults are a healthy assembly."""

    supply_factor: float = 1.0
    """Supply gauge pressure as a fraction of nominal: 0 is a lost supply."""
    stuck: bool = False
    """Stem seized: friction jumps beyond any force the assembly can develop."""
    frozen_sensor: bool = False
    """The travel reading holds the value it had when the fault appeared."""
    noise_factor: float = 1.0
    """Multiplier of the sensor noise (a burst is > 1)."""
    leak_conductance_dm3_s_bar: float = 0.0
    """Extra chamber->atmosphere leak, ISO 6358 conductance."""
    breakaway_factor: float = 1.0
    """Multiplier of the break-away (static) friction, the sliding one unchanged: a dried or
    over-tightened packing, whose slip jumps past the set point make the loop hunt (stick-slip)."""

    def validate(self) -> None:
        """Raise SimError naming the out-of-range fault values."""
        problems = []
        if not 0 <= self.supply_factor <= 1:
            problems.append(f'supply_factor={self.supply_factor!r} must lie in [0, 1]')
        if not self.noise_factor >= 0:
            problems.append(f'noise_factor={self.noise_factor!r} must be >= 0')
        if not (
            math.isfinite(self.breakaway_factor)
            and 1 <= self.breakaway_factor <= MAX_BREAKAWAY_FACTOR
        ):
            problems.append(
                f'breakaway_factor={self.breakaway_factor!r} must lie in [1, '
                f'{MAX_BREAKAWAY_FACTOR:g}]'
            )
        if not self.leak_conductance_dm3_s_bar >= 0:
            problems.append(
                f'leak_conductance_dm3_s_bar={self.leak_conductance_dm3_s_bar!r} must be >= 0'
            )
        if problems:
            raise SimError('faults: ' + '; '.join(problems))


@dataclass(frozen=True, slots=True)
class Reading:
    """What the sensors of one actuator report, and the drive actually applied."""

    travel_mm: float
    chamber_pressure_kpa: float
    supply_pressure_kpa: float
    drive: float
    drive_source: DriveSource


@dataclass(frozen=True, slots=True)
class BatchReading:
    """`Reading` of N actuators, one array of shape (N,) per field."""

    travel_mm: np.ndarray
    chamber_pressure_kpa: np.ndarray
    supply_pressure_kpa: np.ndarray
    drive: np.ndarray
    drive_source: np.ndarray


class _Ops(NamedTuple):
    """The non-arithmetic operations the equations use, for floats or for arrays."""

    maximum: Callable[..., Any]
    absolute: Callable[..., Any]
    sqrt: Callable[..., Any]
    exp: Callable[..., Any]
    sign: Callable[..., Any]
    where: Callable[..., Any]
    clip: Callable[..., Any]
    rint: Callable[..., Any]


def _clip_float(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _where_float(condition: bool, if_true: Any, if_false: Any) -> Any:
    return if_true if condition else if_false


def _sign_float(x: float) -> float:
    return math.copysign(1.0, x)


def _clip_array(x: np.ndarray, lo: Any, hi: Any) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


_FLOAT_OPS = _Ops(max, abs, math.sqrt, math.exp, _sign_float, _where_float, _clip_float, round)
_ARRAY_OPS = _Ops(np.maximum, np.abs, np.sqrt, np.exp, np.sign, np.where, _clip_array, np.rint)


class _Coefficients(NamedTuple):
    """Everything the equations need, derived once from the parameters (SI; floats or arrays)."""

    area_m2: Any
    swept_area_m2: Any
    dead_volume_m3: Any
    preload_n: Any
    rate_n_m: Any
    mass_kg: Any
    damping_n_s_m: Any
    coulomb_n: Any
    static_n: Any
    seized_n: Any
    y_lo_m: Any
    y_hi_m: Any
    charge_c: Any
    charge_b: Any
    discharge_c: Any
    discharge_b: Any
    leak_c: Any
    polytropic_exponent: Any
    ip_lag_s: Any
    dead_band: Any
    supply_pa: Any
    travel_offset_mm: Any
    travel_mm_per_m: Any
    span_mm: Any
    quantum_mm: Any
    travel_noise_mm: Any
    pressure_noise_kpa: Any


def _coefficients(params: Sequence[ActuatorParams]) -> _Coefficients:
    """Per-actuator SI coefficients as arrays of shape (N,)."""

    def column(getter: Callable[[ActuatorParams], float]) -> np.ndarray:
        return np.array([getter(p) for p in params], dtype=float)

    stroke_m = column(lambda p: p.stroke_mm) * 1e-3
    area_m2 = column(lambda p: p.area_cm2) * 1e-4
    lo_pa = column(lambda p: p.bench_kpa[0]) * 1e3
    hi_pa = column(lambda p: p.bench_kpa[1]) * 1e3
    supply_pa = column(lambda p: p.supply_kpa) * 1e3
    rate = area_m2 * (hi_pa - lo_pa) / stroke_m
    y_lo = column(lambda p: p.stop_discharged_mm) * 1e-3
    y_hi = column(lambda p: p.stop_charged_mm) * 1e-3
    stiction = column(lambda p: p.stiction_ratio)
    static = column(lambda p: p.hysteresis) * rate * (y_hi - y_lo) * stiction / (1 + stiction)
    reverse = column(lambda p: p.action == 'reverse').astype(bool)
    span = column(lambda p: p.sensor_span_mm)
    return _Coefficients(
        area_m2=area_m2,
        swept_area_m2=column(lambda p: p.volume_dm3) * 1e-3 / stroke_m,
        dead_volume_m3=column(lambda p: p.dead_volume_dm3) * 1e-3,
        preload_n=area_m2 * lo_pa,
        rate_n_m=rate,
        mass_kg=column(lambda p: p.moving_mass_kg),
        damping_n_s_m=column(lambda p: p.damping_n_s_per_m),
        coulomb_n=static / stiction,
        static_n=static,
        seized_n=10 * (area_m2 * supply_pa + rate * stroke_m),
        y_lo_m=y_lo,
        y_hi_m=y_hi,
        charge_c=column(lambda p: p.charge_conductance_dm3_s_bar) * DM3_S_BAR * RHO0_KG_M3,
        charge_b=column(lambda p: p.charge_critical_ratio),
        discharge_c=column(lambda p: p.discharge_conductance_dm3_s_bar) * DM3_S_BAR * RHO0_KG_M3,
        discharge_b=column(lambda p: p.discharge_critical_ratio),
        leak_c=column(lambda p: p.leak_conductance_dm3_s_bar) * DM3_S_BAR * RHO0_KG_M3,
        polytropic_exponent=column(lambda p: p.polytropic_exponent),
        ip_lag_s=column(lambda p: p.ip_lag_s),
        dead_band=column(lambda p: p.ip_dead_band),
        supply_pa=supply_pa,
        travel_offset_mm=np.where(reverse, 0.0, stroke_m * 1e3),
        travel_mm_per_m=np.where(reverse, 1e3, -1e3),
        span_mm=span,
        quantum_mm=span / (2**SENSOR_BITS - 1),
        travel_noise_mm=column(lambda p: p.travel_noise_mm),
        pressure_noise_kpa=column(lambda p: p.pressure_noise_kpa),
    )


def _laminar_phi(b: Any) -> Any:
    """phi at the start of the laminar range, r = 0.999."""
    x = (LAMINAR_RATIO - b) / (1 - b)
    return np.sqrt(1 - x * x)


def _check_substep(k: _Coefficients, extra_leak_c: np.ndarray, substep_s: float) -> None:
    """Raise SimError unless the explicit parts of a sub-step are stable and non-oscillating.

    Pressure: in the laminar range the chamber relaxes with rate n R T0 C rho0 phi_l / ((1 - 0.999)
    V); explicit Euler needs h below its time constant. Stem: symplectic Euler on the spring plus
    gas stiffness n p_s A A_swept / V needs omega h <= 1.
    """
    volume_min = k.dead_volume_m3 + k.swept_area_m2 * k.y_lo_m
    gain = k.polytropic_exponent * R_AIR_J_KG_K * T0_K / ((1 - LAMINAR_RATIO) * volume_min)
    pressure_rate = gain * np.maximum(
        k.charge_c * _laminar_phi(k.charge_b),
        (k.discharge_c + k.leak_c + extra_leak_c) * _laminar_phi(k.discharge_b),
    )
    gas_rate = k.polytropic_exponent * (k.supply_pa + P_ATM_PA) * k.area_m2 * k.swept_area_m2
    omega = np.sqrt((k.rate_n_m + gas_rate / volume_min) / k.mass_kg)
    limit_s = np.minimum(1 / pressure_rate, 1 / omega)
    if not substep_s > 0 or substep_s > limit_s.min():
        worst = int(np.argmin(limit_s))
        raise SimError(
            f'substep_s={substep_s!r} is not stable: actuator #{worst} needs '
            f'<= {limit_s[worst]:.3g} s (chamber {1 / pressure_rate[worst]:.3g} s, '
            f'stem {1 / omega[worst]:.3g} s)'
        )


def _iso6358(ops: _Ops, p1: Any, p2: Any, c_rho: Any, b: Any) -> Any:
    """ISO 6358 mass flow (kg/s) from p1 to p2, negative when p2 > p1; c_rho = C rho0."""
    p_up = ops.maximum(p1, p2)
    drop = (p1 - p2) / p_up  # signed 1 - r
    r = ops.clip(1.0 - ops.absolute(drop), b, LAMINAR_RATIO)
    x = (r - b) / (1.0 - b)
    laminar = ops.clip(drop * (1.0 / (1.0 - LAMINAR_RATIO)), -1.0, 1.0)
    return c_rho * p_up * ops.sqrt(1.0 - x * x) * laminar


class _State:
    """Mutable plant state: spring compression y, stem velocity v, chamber pressure p, spool."""

    __slots__ = ('y_m', 'v_m_s', 'p_pa', 'spool')

    def __init__(self, y_m: Any, v_m_s: Any, p_pa: Any, spool: Any) -> None:
        self.y_m, self.v_m_s, self.p_pa, self.spool = y_m, v_m_s, p_pa, spool


class _Effective(NamedTuple):
    """Coefficients as the present faults change them."""

    supply_abs_pa: Any
    leak_c: Any
    coulomb_n: Any
    static_n: Any
    noise_factor: Any
    frozen: Any


def _integrate(
    ops: _Ops, k: _Coefficients, e: _Effective, st: _State, u: Any, h: float, n_steps: int
) -> None:
    """Advance the state by n_steps semi-implicit Euler sub-steps of h seconds at spool command
    u."""
    maximum, absolute, sign, where, clip = ops.maximum, ops.absolute, ops.sign, ops.where, ops.clip
    lag_gain = 1.0 - ops.exp(-h / k.ip_lag_s)
    open_gain = 1.0 / (1.0 - k.dead_band)
    dead_band, swept, area, v_dead = k.dead_band, k.swept_area_m2, k.area_m2, k.dead_volume_m3
    c_in, b_in, c_out, b_out = k.charge_c, k.charge_b, k.discharge_c, k.discharge_b
    supply, leak, n_h = e.supply_abs_pa, e.leak_c, k.polytropic_exponent * h
    preload, rate, coulomb, static = k.preload_n, k.rate_n_m, e.coulomb_n, e.static_n
    mass_h = k.mass_kg / h
    mass_h_damped = mass_h + k.damping_n_s_m
    y_lo, y_hi = k.y_lo_m, k.y_hi_m
    rt0 = R_AIR_J_KG_K * T0_K
    y, v, p, s = st.y_m, st.v_m_s, st.p_pa, st.spool
    for _ in range(n_steps):
        s = s + lag_gain * (u - s)
        q_net = _iso6358(
            ops, supply, p, maximum(s - dead_band, 0.0) * open_gain * c_in, b_in
        ) - _iso6358(
            ops, p, P_ATM_PA, maximum(-s - dead_band, 0.0) * open_gain * c_out + leak, b_out
        )
        p = p + n_h * (rt0 * q_net - p * swept * v) / (v_dead + swept * y)
        impulse = mass_h * v + area * (p - P_ATM_PA) - preload - rate * y
        slipping = absolute(impulse) > where(v == 0.0, static, coulomb)
        v = where(slipping, (impulse - coulomb * sign(impulse)) / mass_h_damped, 0.0)
        y_free = y + h * v
        y = clip(y_free, y_lo, y_hi)
        v = where(y == y_free, v, 0.0)
    st.y_m, st.v_m_s, st.p_pa, st.spool = y, v, p, s


_LAMINAR_GAIN = 1.0 / (1.0 - LAMINAR_RATIO)
#: Sensor noise the single simulator draws at once: a numpy call per step cost a tenth of a step.
_NOISE_ROWS = 400


class _KeptCoefficients:
    """The coefficients of :func:`_substeps` as ``derive(k, e, h)`` gives them, derived again only
    when the faults or the sub-step change: derived each period, they cost the single simulator a
    tenth of its step and the compiled batch as much as its sub-steps."""

    def __init__(self, derive: Callable[[_Coefficients, _Effective, float], Any]) -> None:
        self._derive = derive
        self._kept: tuple[_Coefficients, _Effective, float, Any] | None = None

    def __call__(self, k: _Coefficients, e: _Effective, h: float) -> Any:
        kept = self._kept
        if kept is None or kept[0] is not k or kept[1] is not e or kept[2] != h:
            kept = self._kept = (k, e, h, self._derive(k, e, h))
        return kept[3]


class _FloatIntegrator:
    """:func:`_integrate` on Python floats: ``substeps`` (:func:`_substeps` as Python, or
    compiled), one per simulator."""

    def __init__(self, substeps: Callable[..., tuple[float, float, float, float]]) -> None:
        self.substeps = substeps
        self._coefficients = _KeptCoefficients(functools.partial(_substep_coefficients, math.exp))

    def __call__(
        self, _ops: _Ops, k: _Coefficients, e: _Effective, st: _State, u: float, h: float, n: int
    ) -> None:
        st.y_m, st.v_m_s, st.p_pa, st.spool = self.substeps(
            st.y_m, st.v_m_s, st.p_pa, st.spool, u, h, n, *self._coefficients(k, e, h)
        )


def _substep_coefficients(exp: Callable[[Any], Any], k: _Coefficients, e: _Effective, h: float):
    """The coefficients of :func:`_substeps` after (y, v, p, s, u, h, n_steps), as
    :func:`_integrate` derives them; floats or arrays."""
    mass_h = k.mass_kg / h
    return (
        1.0 - exp(-h / k.ip_lag_s),
        1.0 / (1.0 - k.dead_band),
        k.dead_band,
        k.swept_area_m2,
        k.area_m2,
        k.dead_volume_m3,
        k.charge_c,
        k.charge_b,
        k.discharge_c,
        k.discharge_b,
        e.supply_abs_pa,
        e.leak_c,
        k.polytropic_exponent * h,
        k.preload_n,
        k.rate_n_m,
        e.coulomb_n,
        e.static_n,
        mass_h,
        mass_h + k.damping_n_s_m,
        k.y_lo_m,
        k.y_hi_m,
    )


def _substeps(
    y: float,
    v: float,
    p: float,
    s: float,
    u: float,
    h: float,
    n_steps: int,
    lag_gain: float,
    open_gain: float,
    dead_band: float,
    swept: float,
    area: float,
    v_dead: float,
    c_in: float,
    b_in: float,
    c_out: float,
    b_out: float,
    supply: float,
    leak: float,
    n_h: float,
    preload: float,
    rate: float,
    coulomb: float,
    static: float,
    mass_h: float,
    mass_h_damped: float,
    y_lo: float,
    y_hi: float,
) -> tuple[float, float, float, float]:
    """:func:`_integrate`'s sub-steps on floats, every operation of `_Ops` and `_iso6358` written
    out in place; the new (y, v, p, s).

    The single simulator runs it as Python, 4000 sub-steps a second: there the calls to those
    small functions cost about as much as the arithmetic, and written out a step takes 0.5-0.7 of
    the time (docs/performance.md, "Where a plant host's time goes"); a plant host's simulators
    run it compiled by numba (:meth:`ActuatorSim.compile`). ``ActuatorBatch`` runs it compiled,
    once per actuator (:func:`_batch_substeps`): numpy's cost per call made a batch of 28 step
    tests spend 180 us a period in `_integrate`. Each expression keeps the
    operand order of the original, and each written-out operation is the float op it replaces
    (``max(a, b)`` is ``b if b > a else a``, NaN included), so that both give `_integrate`'s bits:
    the tests step them side by side over every preset, drive, fault and source and compare them
    exactly. Change the equations in :func:`_integrate` and here together.
    """
    sqrt, copysign = math.sqrt, math.copysign  # locals: the Python path looks them up faster
    rt0, p_atm = R_AIR_J_KG_K * T0_K, P_ATM_PA
    laminar_hi, laminar_gain = LAMINAR_RATIO, _LAMINAR_GAIN
    span_in, span_out = 1.0 - b_in, 1.0 - b_out
    for _ in range(n_steps):
        s = s + lag_gain * (u - s)
        # _iso6358(supply, p, maximum(s - dead_band, 0.0) * open_gain * c_in, b_in)
        opening = s - dead_band
        c_rho = (0.0 if 0.0 > opening else opening) * open_gain * c_in
        p_up = p if p > supply else supply
        drop = (supply - p) / p_up
        r = 1.0 - abs(drop)
        r = b_in if r < b_in else laminar_hi if r > laminar_hi else r
        x = (r - b_in) / span_in
        laminar = drop * laminar_gain
        laminar = -1.0 if laminar < -1.0 else 1.0 if laminar > 1.0 else laminar
        q_in = c_rho * p_up * sqrt(1.0 - x * x) * laminar
        # _iso6358(p, P_ATM_PA, maximum(-s - dead_band, 0.0) * open_gain * c_out + leak, b_out)
        opening = -s - dead_band
        c_rho = (0.0 if 0.0 > opening else opening) * open_gain * c_out + leak
        p_up = p_atm if p_atm > p else p
        drop = (p - p_atm) / p_up
        r = 1.0 - abs(drop)
        r = b_out if r < b_out else laminar_hi if r > laminar_hi else r
        x = (r - b_out) / span_out
        laminar = drop * laminar_gain
        laminar = -1.0 if laminar < -1.0 else 1.0 if laminar > 1.0 else laminar
        q_net = q_in - c_rho * p_up * sqrt(1.0 - x * x) * laminar
        p = p + n_h * (rt0 * q_net - p * swept * v) / (v_dead + swept * y)
        impulse = mass_h * v + area * (p - p_atm) - preload - rate * y
        if abs(impulse) > (static if v == 0.0 else coulomb):
            v = (impulse - coulomb * copysign(1.0, impulse)) / mass_h_damped
        else:
            v = 0.0
        y_free = y + h * v
        y = y_lo if y_free < y_lo else y_hi if y_free > y_hi else y_free
        if not y == y_free:
            v = 0.0
    return y, v, p, s


#: `_substeps` compiled, set by :func:`_batch_kernel` (a global, so that numba caches the kernel
#: that calls it instead of compiling it again in every process).
_substeps_compiled: Callable[..., tuple[float, float, float, float]] | None = None


def _batch_substeps(y, v, p, s, u, h, n_steps, c) -> None:
    """:func:`_substeps` for each actuator of the arrays, in place, with its coefficients in the
    columns of ``c`` (those of :func:`_substep_coefficients` in its rows); compiled by numba."""
    for i in range(y.shape[0]):
        y[i], v[i], p[i], s[i] = _substeps_compiled(
            y[i],
            v[i],
            p[i],
            s[i],
            u[i],
            h,
            n_steps,
            c[0, i],
            c[1, i],
            c[2, i],
            c[3, i],
            c[4, i],
            c[5, i],
            c[6, i],
            c[7, i],
            c[8, i],
            c[9, i],
            c[10, i],
            c[11, i],
            c[12, i],
            c[13, i],
            c[14, i],
            c[15, i],
            c[16, i],
            c[17, i],
            c[18, i],
            c[19, i],
            c[20, i],
        )


@functools.cache
def _compiled_substeps() -> Callable[..., tuple[float, float, float, float]] | None:
    """:func:`_substeps` compiled by numba (cached on disk beside this module, or in the user's
    cache when that is read-only: about 0.7 s to load, 1 s to import numba), or None without
    numba, whose wheels exist for the platforms rclpy's do but may lag a new Python."""
    global _substeps_compiled
    try:
        import numba
    except ImportError:
        return None
    _substeps_compiled = numba.njit(cache=True, nogil=True)(_substeps)
    return _substeps_compiled


@functools.cache
def _batch_kernel() -> Callable[..., None] | None:
    """:func:`_batch_substeps` compiled by numba (cached as :func:`_compiled_substeps`), or None
    without numba."""
    if _compiled_substeps() is None:
        return None
    import numba

    return numba.njit(cache=True, nogil=True)(_batch_substeps)


def _coefficient_rows(k: _Coefficients, e: _Effective, h: float) -> np.ndarray:
    """:func:`_substep_coefficients` on arrays, one row each: the ``c`` of
    :func:`_batch_substeps`."""
    return np.asarray(
        np.broadcast_arrays(*_substep_coefficients(np.exp, k, e, h)), dtype=np.float64
    )


class _CompiledIntegrator:
    """:func:`_integrate` on arrays through the compiled :func:`_batch_substeps`, with the same
    bits; one per batch."""

    def __init__(self) -> None:
        self._coefficients = _KeptCoefficients(_coefficient_rows)

    def __call__(
        self, _ops: _Ops, k: _Coefficients, e: _Effective, st: _State, u: Any, h: float, n: int
    ) -> None:
        state = [np.array(x, dtype=np.float64) for x in (st.y_m, st.v_m_s, st.p_pa, st.spool)]
        drive = np.ascontiguousarray(np.broadcast_to(u, st.y_m.shape), dtype=np.float64)
        _batch_kernel()(*state, drive, h, n, self._coefficients(k, e, h))
        st.y_m, st.v_m_s, st.p_pa, st.spool = state


#: The drive each source forces, by its number; CONTROLLER's entry is replaced by its drive.
_FORCED_DRIVE = tuple(
    {
        DriveSource.CONTROLLER: 0.0,
        DriveSource.CHARGE: 1.0,
        DriveSource.DISCHARGE: -1.0,
        DriveSource.HOLD: 0.0,
        DriveSource.FAIL_SAFE: -1.0,
    }[source]
    for source in sorted(DriveSource)
)
_FORCED_DRIVE_ARRAY = np.array(_FORCED_DRIVE)
_CONTROLLER = int(DriveSource.CONTROLLER)  # an IntEnum member's lookup costs a call


def _applied_drive(ops: _Ops, source: Any, drive: Any) -> Any:
    """The drive in force: the controller's, or +1 / -1 / 0 forced by CHARGE / DISCHARGE / HOLD, or
    -1 when FAIL_SAFE (a de-energised 3/3 I/P's spring puts its spool on the exhaust side)."""
    if ops is _FLOAT_OPS:
        return drive if source == _CONTROLLER else _FORCED_DRIVE[source]
    return np.where(source == _CONTROLLER, drive, _FORCED_DRIVE_ARRAY[source])


class _Engine:
    """State, faults, sub-stepping and sensors shared by ActuatorSim (floats) and ActuatorBatch."""

    def __init__(
        self,
        params: Sequence[ActuatorParams],
        *,
        scalar: bool,
        seed: int,
        noise: bool,
        substep_s: float,
    ) -> None:
        for p in params:
            p.validate()
        arrays = _coefficients(params)
        _check_substep(arrays, np.zeros(len(params)), substep_s)
        self.ops = _FLOAT_OPS if scalar else _ARRAY_OPS
        self.integrate = (
            _FloatIntegrator(_substeps)
            if scalar
            else _CompiledIntegrator()
            if _batch_kernel() is not None
            else _integrate
        )
        self._arrays = arrays
        self.k = arrays._make(float(a[0]) for a in arrays) if scalar else arrays
        self.scalar = scalar
        self.size = len(params)
        self.substep_s = substep_s
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self._noise_rows: list[list[float]] = []  # the scalar path's next draws, last first
        self.time_s = 0.0
        zero = 0.0 if scalar else np.zeros(self.size)
        self.state = _State(self.k.y_lo_m + zero, zero, P_ATM_PA + zero, zero)
        self.source: Any = (
            DriveSource.CONTROLLER if scalar else np.zeros(self.size, dtype=np.uint8)
        )
        self.drive: Any = zero
        self.effective = self._effective(1.0, False, False, 1.0, 0.0)
        self.last_travel_mm: Any = zero
        self.reading = self.sense(_applied_drive(self.ops, self.source, self.drive))

    def _effective(
        self,
        supply_factor: Any,
        stuck: Any,
        frozen: Any,
        noise_factor: Any,
        leak_dm3_s_bar: Any,
        breakaway_factor: Any = 1.0,
    ) -> _Effective:
        k, where = self.k, self.ops.where
        extra_leak_c = leak_dm3_s_bar * (DM3_S_BAR * RHO0_KG_M3)
        return _Effective(
            supply_abs_pa=P_ATM_PA + supply_factor * k.supply_pa,
            leak_c=k.leak_c + extra_leak_c,
            coulomb_n=where(stuck, k.seized_n, k.coulomb_n),
            static_n=where(stuck, k.seized_n, k.static_n * breakaway_factor),
            noise_factor=noise_factor,
            frozen=frozen,
        )

    def check_leak(self, leak_dm3_s_bar: Any) -> None:
        """Raise SimError if this extra leak makes the chamber too stiff for the sub-step."""
        _check_substep(
            self._arrays,
            np.broadcast_to(leak_dm3_s_bar * (DM3_S_BAR * RHO0_KG_M3), (self.size,)),
            self.substep_s,
        )

    def set_faults(
        self,
        supply_factor: Any,
        stuck: Any,
        frozen: Any,
        noise_factor: Any,
        leak_dm3_s_bar: Any,
        breakaway_factor: Any,
    ) -> None:
        self.check_leak(leak_dm3_s_bar)
        self.effective = self._effective(
            supply_factor, stuck, frozen, noise_factor, leak_dm3_s_bar, breakaway_factor
        )

    def advance(self, dt_s: float) -> tuple[Any, ...]:
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise SimError(f'dt_s={dt_s!r} must be finite and >= 0')
        u = _applied_drive(self.ops, self.source, self.drive)
        n_steps = math.ceil(dt_s / self.substep_s - 1e-9)
        if n_steps:
            self.integrate(
                self.ops, self.k, self.effective, self.state, u, dt_s / n_steps, n_steps
            )
            self.time_s += dt_s
        self.reading = self.sense(u)
        return self.reading

    def stem_travel_mm(self) -> Any:
        """Where the stem is, on the travel sensor's scale, before noise and quantisation."""
        return self.k.travel_offset_mm + self.k.travel_mm_per_m * self.state.y_m

    def sense(self, u: Any) -> tuple[Any, ...]:
        """Sensor values now: travel with noise and 12-bit quantisation, pressures with noise."""
        ops, k, e = self.ops, self.k, self.effective
        if self.noise and self.scalar:
            if not self._noise_rows:  # the stream of one draw of 3 a step, drawn 400 steps at once
                self._noise_rows = self.rng.standard_normal((_NOISE_ROWS, 3)).tolist()[::-1]
            z_travel, z_chamber, z_supply = self._noise_rows.pop()
        elif self.noise:
            z_travel, z_chamber, z_supply = self.rng.standard_normal((3, self.size))
        else:
            z_travel = z_chamber = z_supply = 0.0
        noisy_mm = ops.clip(
            self.stem_travel_mm() + z_travel * e.noise_factor * k.travel_noise_mm, 0.0, k.span_mm
        )
        travel_mm = ops.where(
            e.frozen, self.last_travel_mm, ops.rint(noisy_mm / k.quantum_mm) * k.quantum_mm
        )
        self.last_travel_mm = travel_mm
        pressure_noise = e.noise_factor * k.pressure_noise_kpa
        chamber_kpa = (self.state.p_pa - P_ATM_PA) * 1e-3 + z_chamber * pressure_noise
        supply_kpa = (e.supply_abs_pa - P_ATM_PA) * 1e-3 + z_supply * pressure_noise
        return travel_mm, chamber_kpa, supply_kpa, u, self.source


class ActuatorSim:
    """One actuator in simulated time: set the drive (or force it), advance, read the sensors."""

    def __init__(
        self,
        params: ActuatorParams,
        *,
        seed: int = 0,
        noise: bool = True,
        substep_s: float = DEFAULT_SUBSTEP_S,
    ) -> None:
        self.params = params
        self._engine = _Engine([params], scalar=True, seed=seed, noise=noise, substep_s=substep_s)

    @property
    def time_s(self) -> float:
        """Simulated time since construction."""
        return self._engine.time_s

    def set_drive(self, u: float) -> None:
        """Controller drive, clipped to [-1, 1] (+1 full charge); used while the source is
        CONTROLLER."""
        if not math.isfinite(u):
            raise SimError(f'drive u={u!r} must be finite')
        self._engine.drive = min(max(float(u), -1.0), 1.0)

    def set_drive_source(self, source: DriveSource) -> None:
        """Let the controller drive, or force charge / discharge / hold."""
        try:
            self._engine.source = DriveSource(source)
        except ValueError as err:
            raise SimError(f'drive source {source!r} must be one of {list(DriveSource)}') from err

    def check_faults(self, faults: Faults) -> None:
        """Raise SimError if set_faults(faults) would: out of range, or a leak too fast to
        integrate."""
        faults.validate()
        self._engine.check_leak(faults.leak_conductance_dm3_s_bar)

    def set_faults(self, faults: Faults) -> None:
        """Replace the active faults (Faults() clears them)."""
        faults.validate()
        self._engine.set_faults(
            faults.supply_factor,
            faults.stuck,
            faults.frozen_sensor,
            faults.noise_factor,
            faults.leak_conductance_dm3_s_bar,
            faults.breakaway_factor,
        )

    def compile(self) -> bool:
        """Run the sub-steps compiled by numba from now on, with the same bits (3-4 times faster
        a step), if numba is there; whether they now run compiled. The first call in a process
        imports numba and loads its code, about 1.7 s of CPU: worth it for a process that steps
        simulators for long (a plant host), not for one started to be stopped (a test's cell)."""
        compiled = _compiled_substeps()
        if compiled is not None:
            self._engine.integrate = _FloatIntegrator(compiled)
        return compiled is not None

    def advance(self, dt_s: float) -> Reading:
        """Integrate dt_s seconds in sub-steps and return the sensor reading at the end."""
        return Reading(*self._engine.advance(dt_s))

    def read(self) -> Reading:
        """The reading taken at the end of the last advance (or at construction)."""
        return Reading(*self._engine.reading)

    @property
    def stem_travel_mm(self) -> float:
        """The true stem travel the sensor reads, without its noise and 12-bit steps: the ground
        truth a real cell cannot give, for measuring the model itself (e.g. its slip jumps)."""
        return self._engine.stem_travel_mm()


class ActuatorBatch:
    """N independent actuators (or parameter variants) stepped together on arrays of shape (N,)."""

    def __init__(
        self,
        params: Sequence[ActuatorParams],
        *,
        seed: int = 0,
        noise: bool = True,
        substep_s: float = DEFAULT_SUBSTEP_S,
    ) -> None:
        if not params:
            raise SimError('ActuatorBatch needs at least one ActuatorParams')
        self.params = tuple(params)
        self._engine = _Engine(
            self.params, scalar=False, seed=seed, noise=noise, substep_s=substep_s
        )

    def __len__(self) -> int:
        return self._engine.size

    @property
    def time_s(self) -> float:
        """Simulated time since construction (common to all actuators)."""
        return self._engine.time_s

    def set_drive_source(self, source: DriveSource | Sequence[int] | np.ndarray) -> None:
        """One source for all actuators, or one each."""
        sources = np.broadcast_to(np.asarray(source, dtype=np.int64), (len(self),))
        if not np.isin(sources, [int(s) for s in DriveSource]).all():
            raise SimError(
                f'drive sources {sorted(set(sources.tolist()))} must be DriveSource values'
            )
        self._engine.source = sources.astype(np.uint8)

    def set_faults(self, faults: Faults | Sequence[Faults]) -> None:
        """The same faults for all actuators, or one Faults each."""
        each = [faults] * len(self) if isinstance(faults, Faults) else list(faults)
        if len(each) != len(self):
            raise SimError(f'{len(each)} Faults given for {len(self)} actuators')
        for f in each:
            f.validate()
        columns = {f.name: np.array([getattr(x, f.name) for x in each]) for f in fields(Faults)}
        self._engine.set_faults(
            columns['supply_factor'].astype(float),
            columns['stuck'].astype(bool),
            columns['frozen_sensor'].astype(bool),
            columns['noise_factor'].astype(float),
            columns['leak_conductance_dm3_s_bar'].astype(float),
            columns['breakaway_factor'].astype(float),
        )

    def advance(self, dt_s: float, drive: np.ndarray | float) -> BatchReading:
        """Integrate dt_s seconds at the given controller drives (clipped to [-1, 1]); read
        sensors."""
        u = np.broadcast_to(np.asarray(drive, dtype=float), (len(self),))
        if not np.isfinite(u).all():  # the cheap test each period, the names on a failure
            bad = np.flatnonzero(~np.isfinite(u))
            raise SimError(f'drive must be finite; actuators {bad.tolist()} got {u[bad].tolist()}')
        self._engine.drive = np.clip(u, -1.0, 1.0)
        return BatchReading(*self._engine.advance(dt_s))

    def read(self) -> BatchReading:
        """The reading taken at the end of the last advance (or at construction)."""
        return BatchReading(*self._engine.reading)


def with_overrides(params: ActuatorParams, **changes: Any) -> ActuatorParams:
    """A validated copy of params with some fields changed (parameter variants for a batch)."""
    unknown = sorted(set(changes) - {f.name for f in fields(ActuatorParams)})
    if unknown:
        raise SimError(f'unknown actuator parameters {unknown}')
    variant = replace(params, **changes)
    variant.validate()
    return variant
