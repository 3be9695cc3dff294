# actuator_sim defaults. The actuator is a Table 1 preset by name, or (actuator: '') the geometry
# parameters stroke_mm, area_cm2, volume_dm3, supply_kpa, bench_kpa, action.
/**:
  ros__parameters:
    actuator: R1-400 Polna
    publish_rate_hz: 400.0
    real_time_factor: 1.0
    noise: true
    seed: 0
    # Fail action: under the controller, no fresh actuator/drive for drive_timeout_s de-energises the I/P
    # (FAIL_SAFE: the stem vents to its fail position x1); a forced charge/discharge/hold lapses back to the
    # controller unless its owner renews it (actuator/renew) within forcing_lease_s. See docs/safety.md.
    drive_timeout_s: 1.0
    forcing_lease_s: 1.5
