"""PID with setpoint ramp at 400 Hz on normalised stem travel, and the positioner_controller
node."""
