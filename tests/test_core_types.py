"""The shared domain types of gcs/core and gcs/mavlink: knock, knock schedule, geofence,
status text, endpoint, signing key, and the CLI toolkit."""

import argparse
import math

import numpy as np
import pytest

from gcs.core import cli_toolkit
from gcs.core.geofence import LOWEST_FLIGHT_Z_M, Geofence
from gcs.core.knock import Knock, KnockSchedule, parse_knock
from gcs.mavlink.endpoint import resolve_udp
from gcs.mavlink.signing_key import SigningKeyError, parse_signing_key
from gcs.mavlink.status_text import StatusText


def test_a_knock_takes_a_named_axis_or_a_vector_and_keeps_the_sign():
    named = Knock(1.0, -0.02, "y")
    assert named.axis == (0.0, 1.0, 0.0) and named.axis_name == "y"
    assert named.impulse_vec_Ns == pytest.approx((0.0, -0.02, 0.0))
    diagonal = Knock(1.0, 0.01, (0.0, 3.0, 4.0))
    assert diagonal.axis == pytest.approx((0.0, 0.6, 0.8)) and diagonal.axis_name == "(0, 0.6, 0.8)"
    assert parse_knock("5:-0.02:y") == named.__class__(5.0, -0.02, "y")
    for bad in (dict(t_s=-1.0, impulse_Ns=0.01), dict(t_s=1.0, impulse_Ns=math.nan)):
        with pytest.raises(ValueError):
            Knock(**bad)
    with pytest.raises(ValueError, match="axis"):
        Knock(1.0, 0.01, "w")
    with pytest.raises(ValueError, match="within"):
        parse_knock("1:11")


def test_a_schedule_counts_from_mission_time_or_waits_for_its_start():
    knocks = [Knock(0.5, 0.01), Knock(0.2, 0.01, "z")]
    mission = KnockSchedule(knocks)
    assert [k.t_s for k in mission.due(0.3)] == [0.2] and mission.remaining == 1
    waiting = KnockSchedule(knocks, t0_s=None)
    assert waiting.next_s() is None and waiting.due(100.0) == []
    waiting.start(10.0)
    waiting.start(20.0)  # only the first start counts
    assert waiting.next_s() == pytest.approx(10.2)
    assert waiting.due(10.19) == [] and len(waiting.due(10.5)) == 2
    assert waiting.delivered == 2 and waiting.next_s() is None


def test_one_geofence_for_the_station_and_the_evaluator():
    fence = Geofence(x_m=(-1.0, 2.0))
    assert fence.contains((2.0, 0.0, 3.0)) and not fence.contains((2.01, 0.0, 1.0))
    assert fence.contains((0.0, 0.0, 0.0))  # the station lands on the floor: no lower wall
    assert not fence.contains((0.0, 0.0, 0.05), z_min_m=LOWEST_FLIGHT_Z_M)
    assert not fence.contains((math.nan, 0.0, 1.0))
    rows = np.array([[0.0, 0.0, 1.0], [0.0, 3.5, 1.0], [0.0, 0.0, 0.05], [0.0, 0.0, math.nan]])
    expect = [fence.contains(r, z_min_m=LOWEST_FLIGHT_Z_M) for r in rows]
    assert fence.contains_rows(rows, z_min_m=LOWEST_FLIGHT_Z_M).tolist() == expect
    with pytest.raises(ValueError, match=r"geofence\.x_m"):
        Geofence(x_m=(1.0, -1.0))


def test_status_text_heard_and_said():
    heard = StatusText.heard(2.5, 4, b"Armed\x00\x00")
    assert heard == StatusText(2.5, 4, "Armed")
    said = StatusText.said(6, "x" * 60)
    assert said.t_s is None and len(said.text) == 50 and said.payload() == b"x" * 50


def test_a_udp_endpoint_resolves_to_its_socket_address():
    ep = resolve_udp("127.0.0.1:51001")
    assert (ep.kind, ep.host, ep.port, ep.text) == ("udpout", "127.0.0.1", 51001, ep.text)
    assert ep.sockaddr == ("127.0.0.1", 51001) and not ep.listening
    assert resolve_udp("127.0.0.1:0", passive=True).listening
    with pytest.raises(ValueError, match="IPv6"):
        resolve_udp("::1:5000")


def test_one_signing_key_error_for_both_sides():
    with pytest.raises(SigningKeyError, match="not hexadecimal"):
        parse_signing_key("zz" * 32)
    assert issubclass(SigningKeyError, ValueError)


def test_parser_errors_become_one_usage_line_naming_the_help():
    parser = cli_toolkit.CliParser(prog="tool")
    sub = parser.add_subparsers(dest="cmd", parser_class=cli_toolkit.CliParser)
    sub.add_parser("run").add_argument("--n", type=cli_toolkit.count)
    with pytest.raises(cli_toolkit.UsageError) as err:
        parser.parse_args(["run", "--n", "0"])
    line = cli_toolkit.usage_line("tool", err.value)
    assert line == (
        "tool: error: argument --n: expected an integer >= 1, got '0' (see tool run --help)"
    )
    assert cli_toolkit.usage_line("tool", "two\nlines") == "tool: error: two"


@pytest.mark.parametrize(
    ("check", "text", "ok"),
    [
        (cli_toolkit.number(0.0, 1.0), "1", True),
        (cli_toolkit.number(0.0, 1.0), "1.5", False),
        (cli_toolkit.number(0.0, 1.0), "nan", False),
        (cli_toolkit.positive, "0", False),
        (cli_toolkit.non_negative, "0", True),
        (cli_toolkit.seed, str(2**63), False),
        (cli_toolkit.seed, "7", True),
        (cli_toolkit.key_value, "a=b", True),
        (cli_toolkit.key_value, "ab", False),
    ],
)
def test_validators(check, text, ok):
    if ok:
        check(text)
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            check(text)


def test_clean_json_turns_every_non_finite_float_into_null():
    doc = {"a": math.nan, "b": [1.0, math.inf, {"c": -math.inf}], "d": (2.0,), "e": "x"}
    assert cli_toolkit.clean_json(doc) == {
        "a": None,
        "b": [1.0, None, {"c": None}],
        "d": [2.0],
        "e": "x",
    }
