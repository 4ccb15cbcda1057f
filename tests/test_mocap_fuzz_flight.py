"""20,000 hostile mocap datagrams during a real-time `--sim` hover flight (`benchmarks.mocap_fuzz`
runs longer campaigns): the flight stays balanced, exits 0, and every class is counted in
the run's files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from benchmarks.mocap_fuzz import run_campaign

# In CI (the brief asks for it): a hover without knocks has the margin the paper flight lacks.
pytestmark = pytest.mark.realtime

N_DATAGRAMS = 20_000
# Loopback UDP loses nothing unless a receive buffer overflows (a stalled station loop on
# a loaded machine): counted must equal sent up to that.
KERNEL_DROP_ALLOWANCE = 0.02


def _within(counted: int, sent: int) -> bool:
    return sent * (1.0 - KERNEL_DROP_ALLOWANCE) <= counted <= sent


def test_fuzzed_hover_stays_balanced_and_counts_every_class(tmp_path):
    fig = run_campaign(N_DATAGRAMS, 10.0, seed=4, runs_dir=tmp_path, max_wall_s=80.0)
    assert fig["exit_code"] == 0, fig["failsafes"]
    assert fig["balanced"] and not fig["failsafes"]
    assert fig["datagrams_sent"] - fig["fuzz"]["sent"]["corrupted"] == N_DATAGRAMS

    folder = Path(fig["run_folder"])
    health = json.loads((folder / "health.json").read_text())
    rx, gate = health["mocap_receiver"], health["mocap_gate"]
    sent = fig["fuzz"]["sent"]
    expected = fig["fuzz"]["malformed_kinds"]
    assert set(expected) >= {"short", "overrun", "item_size", "non_finite"}
    for kind, n in expected.items():
        assert _within(rx[f"malformed_{kind}"], n), (kind, rx, expected)
    assert _within(rx["malformed"], sum(expected.values()))
    assert _within(rx["foreign"], sent["second_sender"])
    assert health["mocap_foreign_senders"] and health["mocap_sender"]
    # Frames that reach the station one per poll (the receiver hands on the newest and
    # counts the others as superseded): each absurd one is refused for its frame number,
    # each corrupted one for its contents, and none becomes the track.
    superseded = rx["superseded"]
    absurd, corrupted = sent["absurd"], sent["corrupted"]
    assert gate["frame_number_jumps"] <= absurd
    assert gate["frame_number_jumps"] + superseded >= (1.0 - KERNEL_DROP_ALLOWANCE) * absurd
    judged = gate["implausible"] + gate["pendulum_implausible"]
    assert corrupted >= 100 and 0.5 * corrupted <= judged <= corrupted
    assert gate["out_of_bounds"] > 0 and gate["position_jumps"] > 0
    assert gate["pendulum_implausible"] > 0

    events = (folder / "events.log").read_text()
    assert "mocap frames from another sender ignored" in events
    assert "its number breaks the stream's" in events
    assert "mocap frame rejected (out of bounds): vehicle at (" in events
    assert "mocap receiver counters: " in events and "malformed_overrun" in events
    assert not re.search(r"\d{20}", events)  # no 300-digit coordinates anywhere
    # Rate-limited: a line or two a second, not one per bad datagram.
    assert len(events.splitlines()) < 200
    timing = json.loads((folder / "timing.json").read_text())
    assert timing["frames"] > 1000
