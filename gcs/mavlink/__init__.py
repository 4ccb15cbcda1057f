"""MAVLink: set-point encoding and decoding, signing, autopilot dialects, datagram parsing."""
