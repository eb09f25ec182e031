"""Simulated off-road drives: procedural world, HDL-64E ray caster, GNSS/IMU, bag writer."""
