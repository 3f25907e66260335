"""A kinematic vehicle that answers MAVLink like PX4 or ArduPilot (the built-in SITL)."""
