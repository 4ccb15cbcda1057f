"""Latency profiles: `paper`, `ideal`, milliseconds split 1 : 3, bad values refused."""

import pytest

from gcs.core.profiles import LATENCY_PROFILES, parse_latency


def test_named_profiles():
    assert parse_latency("paper").total_s == pytest.approx(0.040)
    assert parse_latency("paper").mocap_s == pytest.approx(0.010)
    assert parse_latency("ideal").total_s == 0.0
    assert set(LATENCY_PROFILES) == {"paper", "ideal"}


def test_milliseconds_split_like_the_paper():
    p = parse_latency("80")
    assert p.total_s == pytest.approx(0.080)
    assert p.mocap_s == pytest.approx(0.020)


@pytest.mark.parametrize("bad", ["fast", "-5", "nan", "1e9", ""])
def test_bad_latency_is_a_value_error(bad):
    with pytest.raises(ValueError, match="bad latency"):
        parse_latency(bad)
