# What the positioner controller is doing, published every control cycle or at a set rate.

uint8 AUTO=0            # PID follows positioner/command
uint8 MANUAL=1          # no drive published; someone else (the autotune) owns the actuator
uint8 OUT_OF_SERVICE=2  # no drive published

std_msgs/Header header  # frame_id: ActuatorState.FRAME_ID (the stem)
uint8 mode
float64 command_pct   # CV from the external controller, %
float64 setpoint_pct  # setpoint after the ramp generator, %
float64 travel_pct    # measured travel in % of the travel range x1..x2 (CV scale)
float64 error_pct     # setpoint_pct - travel_pct
float64 drive         # controller output, -1..1
float64 kp
float64 ti_s
float64 td_s
float64 tr_s
bool stale_input      # no actuator/state for more than 20 control periods
