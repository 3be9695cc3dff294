# actuator_sim defaults. The actuator is a Table 1 preset by name, or (actuator: '') the geometry
# parameters stroke_mm, area_cm2, volume_dm3, supply_kpa, bench_kpa, action.
/**:
  ros__parameters:
    actuator: R1-400 Polna
    publish_rate_hz: 400.0
    real_time_factor: 1.0
    noise: true
    seed: 0
