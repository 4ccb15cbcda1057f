"""Quadrotor with an inverted pendulum: physics, motors, onboard attitude loop, MAVLink vehicle."""
