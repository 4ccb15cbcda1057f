"""flypend ground station: cascade ADRC / LQR control, MAVLink link, supervisor, telemetry."""
