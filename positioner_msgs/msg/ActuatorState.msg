# State of one single-action pneumatic actuator as its sensors report it.
# Published by actuator_sim (or a real positioner's I/O) at the control rate, sensor-data QoS.

uint8 CONTROLLER=0   # drive follows actuator/drive (the positioner controller)
uint8 CHARGE=1       # drive forced to +1 by the actuator/charge service
uint8 DISCHARGE=2    # drive forced to -1 by the actuator/discharge service
uint8 HOLD=3         # both I/P paths closed by the actuator/hold service
uint8 FAIL_SAFE=4    # no fresh actuator/drive for drive_timeout_s: the I/P is de-energised, the
                     # chamber vents and the spring takes the stem to its fail position x1_mm
                     # (drive -1): CV 0 % under direct action, CV 100 % under reverse; air-to-close
                     # valves fail open, air-to-open ones closed (every preset: docs/safety.md)

# CHARGE, DISCHARGE and HOLD are leased: each lapses back to CONTROLLER unless its owner renews it
# (the actuator/renew service) within the simulator's forcing_lease_s.

# header.frame_id of ActuatorState and PositionerStatus: travel is measured along the valve stem.
string FRAME_ID="stem"

std_msgs/Header header
float64 travel_mm             # stem position sensor, mm
float64 chamber_pressure_kpa  # chamber pressure, kPa gauge
float64 supply_pressure_kpa   # supply pressure, kPa gauge
float64 drive                 # I/P drive actually applied: -1 full discharge .. +1 full charge
uint8 drive_source            # which of the constants above is in force
