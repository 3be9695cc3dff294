"""Reference figures of the paper that the suite is measured against."""

from __future__ import annotations

# Fig. 21: the overall tuning time is almost linear in the chamber volume, from about 20 s at the
# smallest chamber of Table 1 (0.063 dm3) to about 80 s at the largest (5.0 dm3).
FIG21_POINTS = ((0.063, 20.0), (5.0, 80.0))


def fig21_tuning_time_s(volume_dm3: float) -> float:
    """The tuning time Fig. 21's line gives for a chamber of ``volume_dm3`` (extrapolated
    linearly)."""
    (v0, t0), (v1, t1) = FIG21_POINTS
    return t0 + (t1 - t0) * (volume_dm3 - v0) / (v1 - v0)


GEOMETRY_ACTUATORS = {
    # name: positioner_sim.model.params_from_geometry arguments; actuators that are no preset, from
    # below Table 1's smallest to above its largest, used by the tests and the benchmarks.
    'smaller than AT63SR5': dict(
        stroke_mm=10.0, area_cm2=25.0, volume_dm3=0.03, supply_kpa=600.0, bench_kpa=(100.0, 300.0)
    ),
    'smaller than AT63SR5, longer stroke': dict(
        stroke_mm=15.0, area_cm2=25.0, volume_dm3=0.04, supply_kpa=600.0, bench_kpa=(100.0, 300.0)
    ),
    'a little faster than AT63SR5': dict(
        stroke_mm=12.0, area_cm2=30.0, volume_dm3=0.04, supply_kpa=500.0, bench_kpa=(100.0, 300.0)
    ),
    'between AT63SR5 and 3271': dict(
        stroke_mm=16.0, area_cm2=50.0, volume_dm3=0.08, supply_kpa=500.0, bench_kpa=(100.0, 300.0)
    ),
    'between 3271 and R250, reverse': dict(
        stroke_mm=25.0,
        area_cm2=150.0,
        volume_dm3=0.375,
        supply_kpa=300.0,
        bench_kpa=(40.0, 200.0),
        action='reverse',
    ),
    'between 271 and R1-400': dict(
        stroke_mm=25.0, area_cm2=400.0, volume_dm3=1.0, supply_kpa=400.0, bench_kpa=(80.0, 240.0)
    ),
    'larger than R1000': dict(
        stroke_mm=60.0, area_cm2=1200.0, volume_dm3=6.0, supply_kpa=400.0, bench_kpa=(80.0, 240.0)
    ),
}
