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
