"""The neutral core: frames, scenarios, knocks, geofence, metrics, config loading and the CLI
toolkit.

It imports nothing else of flypend, so every side (control, mocap, MAVLink, simulator,
station, evaluator) can use it.
"""
