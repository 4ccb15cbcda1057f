"""Motion capture: Vicon UDP codec, receiver, emitter, frames and the pendulum state."""
