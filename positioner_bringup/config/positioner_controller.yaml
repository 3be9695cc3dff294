# positioner_controller defaults: the expert setting the paper reports for the R1-400 (Fig. 20 text),
# on a 20 mm travel. The autotune replaces kp, ti_s, td_s, tr_s, x1_mm and x2_mm with measured values.
# Write floats with a decimal point: an integer would not match the declared double type.
/**:
  ros__parameters:
    kp: 9.6                     # drive per fraction of the travel range x1..x2
    ti_s: 61.0
    td_s: 0.07
    tr_s: 15.2                  # a 100 % CV step takes tr_s to pass through the ramp
    x1_mm: 0.0                  # travel after full discharge
    x2_mm: 20.0                 # travel after full charge (x2 < x1 is legal)
    action: direct              # direct: CV 0..100 % is x1..x2; reverse: x2..x1
    derivative_filter_n: 10.0   # derivative filter time constant td_s / N
    integral_deadband: 0.0005   # integral holds within 0.05 % of the setpoint (criterion (d): 0.1 %)
    mode: auto                  # auto | manual | out_of_service
    rate_hz: 400.0              # 2.5 ms, the paper's PID sample time: the actuator/state rate (read-only)
    trigger: sample             # sample: a cycle on each fresh actuator/state; timer: on a rate_hz timer (read-only)
    status_rate_hz: 25.0        # positioner/status rate, plus one at each command or mode change; 0: every cycle (read-only)
    stamp_tolerance_s: 5.0      # an actuator/state stamped further from this node's clock is refused and counted
    # Valve diagnostics (/diagnostics statuses, PositionerStatus.alarms). The autotune sets t_up_s and t_down_s;
    # 0 = not identified: the scaled thresholds take the core's unscaled defaults.
    t_up_s: 0.0
    t_down_s: 0.0
    diagnostics:
      supply_nominal_kpa: 0.0       # 0: the first supply reading after start
      # Scaled thresholds: 0 = the core's value scaled from t_up_s, t_down_s (see
      # DiagnosticThresholds.for_time_constants: the deviation, saturation and stiction windows from the slower
      # one, the leak's and the stuck stem's from T_up / T_down); a positive value is yours and wins.
      deviation_time_s: 0.0         # |set point - travel| beyond deviation_band_pct this long (AUTO): WARN
      no_motion_charge_s: 0.0       # drive >= no_motion_drive charging this long, travel moved < the band: ERROR
      no_motion_discharge_s: 0.0    # ... discharging
      saturation_time_s: 0.0        # drive pinned at +-saturation_drive (or integrator clamped) this long: WARN
      hold_settle_s: 0.0            # set point unchanged this long: its step is over (stiction judged)
      leak_settle_s: 0.0            # travel in the band this long, set point unchanged: holding (leak judged)
      leak_time_s: 0.0              # mean holding drive over this long beyond leak_drive: leak WARN
      stiction_window_s: 0.0        # stiction_reversals error reversals within this long: stiction WARN
      deviation_band_pct: 2.0
      saturation_drive: 0.995
      supply_low_fraction: 0.85     # supply below this fraction of nominal: WARN
      supply_lost_fraction: 0.3     # below this: ERROR
      supply_time_s: 0.2            # ... once it lasted this long
      frozen_time_s: 0.5            # travel reading bit-identical this long after it showed noise: ERROR
      range_margin_pct: 5.0         # travel outside -5 .. 105 % ...
      implausible_time_s: 0.05      # ... this long: ERROR
      noise_limit_pct: 0.2          # travel noise std beyond this: WARN ...
      noise_window_s: 0.25          # ... over this window
      leak_drive: 0.025             # the I/P's closed band (0.02) and a margin for a short window's noise
      no_motion_drive: 0.8          # a drive this hard moves a healthy stem at once
      stiction_swing_pct: 0.25
      stiction_reversals: 4
      counter_dead_band_pct: 0.5    # total travel and reversals count past this
