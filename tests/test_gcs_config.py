"""The one configuration file: its defaults, overrides, errors naming the key, the example file."""

import re

import pytest

from gcs.station.config import ConfigError, FlypendConfig, load_config, with_overrides
from gcs.station.station_config import Geofence, StationConfig


def _write(tmp_path, text):
    path = tmp_path / "flypend.toml"
    path.write_text(text)
    return path


def test_defaults_match_the_issue():
    cfg = load_config(None)
    assert cfg == FlypendConfig()
    st = cfg.station
    assert st.link == "udpin:0.0.0.0:14540"
    assert st.mocap_bind == "0.0.0.0:51001"
    assert st.estimate_timeout_s == 0.1 and st.mocap_lost_land_s == 0.5
    assert st.preflight_rate_fraction == 0.9 and st.link_rate_hz == 50.0
    assert cfg.mocap.vehicle_object == "quad" and cfg.mocap.pendulum_object == "pendulum"


def test_file_overrides_sections(tmp_path):
    path = _write(
        tmp_path,
        """
[station]
link = "tcp:127.0.0.1:5760"
link_rate_hz = 100
[station.geofence]
x_m = [-1.5, 1.5]
[mocap]
vehicle_object = "cf1"
""",
    )
    cfg = load_config(path)
    assert cfg.station.link == "tcp:127.0.0.1:5760"
    assert cfg.station.link_rate_hz == 100.0
    assert cfg.station.geofence.x_m == (-1.5, 1.5)
    assert cfg.station.geofence.y_m == Geofence().y_m
    assert cfg.mocap.vehicle_object == "cf1"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[station]\nlink_rate = 5\n", "station.link_rate"),
        ("[station]\nlink_rate_hz = -5\n", "link_rate_hz must be a positive"),
        ("[stations]\n", "unknown section [stations]"),
        ("[station.geofence]\nx_m = [1, -1]\n", "geofence.x_m"),
        ('[station]\nrerun = "sometimes"\n', "rerun 'sometimes'"),
        ('[mocap]\nvehicle_object = "a"\npendulum_object = "a"\n', "must differ"),
        ('[station]\nmocap_bind = "nohost"\n', "bad address"),
        ("[station\n", "not valid TOML"),
        ("[station]\nrealtime_priority = 100\n", "realtime_priority must be an integer 0-99"),
        ("[station]\nrealtime_priority = 1.5\n", "station.realtime_priority"),
        ("[station]\nbusy_poll_ms = -1\n", "busy_poll_ms must be >= 0"),
        ("[station]\nbusy_poll_ms = 10\n", "shorter than the mocap frame period (10 ms)"),
        ("[station]\nmocap_rate_hz = 200\nbusy_poll_ms = 6\n", "period (5 ms), got 6"),
        ('[station]\nbusy_poll_ms = "5"\n', "station.busy_poll_ms"),
        ("[station]\nvehicle_sysid = 0\n", "vehicle_sysid must be an integer 1-255, got 0"),
        ('[station]\nvehicle_sysid = "1"\n', "station.vehicle_sysid: expected an integer"),
        ("[station]\nvehicle_sysid = 1.0\n", "station.vehicle_sysid: expected an integer"),
    ],
)
def test_bad_files_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(_write(tmp_path, text))


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")


def test_overrides_validate_again():
    cfg = with_overrides(FlypendConfig(), station={"link": "udpout:127.0.0.1:1"})
    assert cfg.station.link == "udpout:127.0.0.1:1"
    with pytest.raises(ConfigError, match="mocap_lost_land_s"):
        with_overrides(cfg, station={"mocap_lost_land_s": 0.05})


def test_geofence_contains():
    fence = Geofence()
    assert fence.contains((0.0, 0.0, 0.8))
    assert not fence.contains((3.1, 0.0, 0.8))
    assert not fence.contains((0.0, -3.5, 0.8))
    assert not fence.contains((0.0, 0.0, 3.2))


def test_station_rejects_bad_fraction():
    with pytest.raises(ValueError, match="preflight_rate_fraction"):
        StationConfig(preflight_rate_fraction=1.5)


def _keys(obj, path):
    import dataclasses

    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _keys(value, f"{path}.{f.name}")
        else:
            yield path, f.name


def test_example_config_lists_every_key():
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "docs" / "example_config.toml"
    example = load_config(path)  # every key in it is a valid key
    # The station's and mocap's values are the defaults; the control law's defaults move
    # with its tuning, so for [control] only the keys are checked.
    assert example.station == FlypendConfig().station
    assert example.mocap == FlypendConfig().mocap
    text = path.read_text()
    tables = {}
    current = None
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            current = stripped[1:-1]
            tables[current] = set()
        elif current is not None and "=" in stripped:
            key = stripped.lstrip("# ").split("=", 1)[0].strip()
            tables[current].add(key)
    cfg = FlypendConfig()
    missing = [
        f"{table}.{key}"
        for section in ("control", "mocap", "station")
        for table, key in _keys(getattr(cfg, section), section)
        if key not in tables.get(table, set())
    ]
    assert missing == [], "run: python docs/make_example_config.py"
