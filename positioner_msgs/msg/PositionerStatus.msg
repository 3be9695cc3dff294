# What the positioner controller is doing, at status_rate_hz (the 400 Hz detail is actuator/state).
# It carries the travel range and action, so that the stem travel of actuator/state can be put on the
# CV scale at the full sample rate offline.

# Every mode publishes a drive on actuator/drive every control cycle (the drive is a flow and the
# actuator keeps the last one it got, so no mode may leave an earlier one in force); a mode change
# takes effect from the next drive, within the control period.
uint8 AUTO=0            # the PID follows positioner/command; a return to AUTO starts at the stem
uint8 MANUAL=1          # the stem is held where it is (drive 0: both I/P paths closed), unless the
                        # owner of an experiment moves it: the autotune by the actuator's forced
                        # sources, the signature test by positioner/manual_drive
uint8 OUT_OF_SERVICE=2  # the stem is held where it is (drive 0); the autotune and the signature
                        # test refuse to run, the simulator refuses forced sources

uint8 DIRECT=0          # action: CV 0..100 % is x1_mm..x2_mm
uint8 REVERSE=1         # action: CV 0..100 % is x2_mm..x1_mm

# alarms: one bit per valve diagnostics detector in WARN or ERROR (the /diagnostics statuses say why).
# They must equal positioner_controller.diagnostics.ALARM_BITS (a test checks it).
uint32 ALARM_TRAVEL_DEVIATION=1
uint32 ALARM_DRIVE_SATURATION=2
uint32 ALARM_SUPPLY_PRESSURE=4
uint32 ALARM_TRAVEL_SENSOR=8
uint32 ALARM_LEAK=16
uint32 ALARM_STICTION=32

std_msgs/Header header  # frame_id: ActuatorState.FRAME_ID (the stem)
uint8 mode
float64 command_pct   # CV from the external controller, %
float64 setpoint_pct  # setpoint after the ramp generator, %
float64 travel_pct    # measured travel in % of the travel range x1..x2 (CV scale)
float64 error_pct     # setpoint_pct - travel_pct
float64 drive         # controller output, -1..1: the PID's, the hold drive 0 or the manual drive
float64 kp
float64 ti_s
float64 td_s
float64 tr_s
float64 x1_mm         # travel after full discharge, mm
float64 x2_mm         # travel after full charge, mm
uint8 action          # DIRECT or REVERSE
bool stale_input      # no actuator/state for more than 20 control periods
uint32 alarms          # ALARM_* bits of the detectors not OK
