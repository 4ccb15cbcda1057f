"""What the run-health report calls an anomaly."""

from __future__ import annotations


def test_normal_traffic_counters_are_never_anomalies():
    from gcs.mavlink.link_records import LinkCounters
    from gcs.station.run_health import anomalies, counters_of

    counters = LinkCounters(sent=100, received=120, datagrams=120, heartbeats_sent=3)
    assert anomalies(counters_of(counters)) == {}
    counters.truncated = 2
    assert anomalies(counters_of(counters)) == {"truncated": 2}
