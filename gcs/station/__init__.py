"""The ground station: the pure per-frame core, supervisor, engage, mission, link, telemetry
and the realtime shell around them."""
