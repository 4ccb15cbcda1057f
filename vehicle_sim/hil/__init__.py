"""Firmware in the loop: real autopilot firmware flies `flypend-sim`'s physics.

`motor_model` turns the firmware's motor outputs into rotor speeds in the firmware's frame
order; `physics` runs the coupled quadrotor-pendulum model on the firmware's clock with
the mocap stream, the pendulum stand and the knocks; one module per firmware interface
speaks the wire protocol (`ardupilot_json`, `px4_mavlink`).
"""
