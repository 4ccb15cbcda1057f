"""MavLink against the bundled simulator `flypend-sim`, in real time over loopback.

One simulator process per test; each test is bounded to a few seconds of wall time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import pytest
from test_link_fake_vehicle import attitude_command

from gcs.station.engage import EngageSequence, EngageState
from gcs.station.link import MavLink
from vehicle_sim.params import SimParams

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime

KEY = bytes(range(100, 132))
HOVER = SimParams().hover_thrust_norm


def start_sim(port: int, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "vehicle_sim.cli"]
    proc = subprocess.Popen(
        [*cmd, "--mavlink", f"udpout:127.0.0.1:{port}", "--mocap-out", "off", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    ready = proc.stdout.readline()
    assert ready.startswith("flypend-sim ready:"), ready + proc.stderr.read()
    return proc


def stop_sim(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def fly_real_time(link, seq, duration_s, cmd):
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        now = time.monotonic()
        link.poll(now)
        if link.can_transmit:
            link.send_attitude_target(replace(cmd, t_s=now))
        if seq is not None and not seq.done:
            seq.step(now)
        time.sleep(0.01)


@pytest.fixture
def sim_link(request):
    """A listening link and a simulator streaming to it (indirect parameters: sim flags)."""
    sim_args = getattr(request, "param", ())
    key = KEY if "--signing-key" in sim_args else None
    link = MavLink("udpin:127.0.0.1:0", signing_key=key)
    proc = start_sim(link.local_address[1], *sim_args)
    yield link, proc
    link.close()
    stop_sim(proc)


def test_px4_sim_detected_engaged_and_hovering(sim_link):
    link, proc = sim_link
    seq = EngageSequence(link)
    fly_real_time(link, seq, 3.0, attitude_command(thrust=HOVER, level=HOVER))
    assert link.vehicle is not None and link.vehicle.autopilot == "px4"
    assert seq.engaged, seq.reason
    assert [s for _, s, _ in seq.history] == [
        EngageState.WAIT_VEHICLE,
        EngageState.WAIT_READY,
        EngageState.STREAMING,
        EngageState.SET_MODE,
        EngageState.ARMING,
        EngageState.ENGAGED,
    ]
    assert link.status.armed and link.status.mode == "OFFBOARD"
    assert link.status.landed_state == 2  # in the air, started in hover
    assert link.status.heartbeat_age_s(time.monotonic()) < 1.5
    assert link.attitude is not None and link.local_position is not None
    assert link.local_position.z < -0.3  # NED: above the floor
    assert link.counters.command_timeouts == 0 and link.counters.bad_data == 0
    link.close()
    stopped = stop_sim(proc)
    fields = dict(f.split("=", 1) for f in stopped.split()[2:] if "=" in f)
    assert int(fields["setpoints_accepted"]) >= 0.9 * link.counters.setpoints_sent
    assert int(fields["bad_data"]) == 0 and int(fields["setpoints_rejected"]) == 0


@pytest.mark.parametrize("sim_link", [("--autopilot", "ardupilot")], indirect=True)
def test_ardupilot_sim_takes_the_ardupilot_path(sim_link):
    link, _proc = sim_link
    seq = EngageSequence(link)
    fly_real_time(link, seq, 3.0, attitude_command(thrust=0.9, level=HOVER))
    assert link.vehicle is not None and link.vehicle.autopilot == "ardupilot"
    assert seq.engaged, seq.reason
    states = [s for _, s, _ in seq.history]
    assert EngageState.READ_GUID_OPTIONS in states and EngageState.STREAMING not in states
    assert link.ardupilot_thrust_confirmed
    assert link.thrust_field == "thrust_norm_level"
    assert link.status.armed and link.status.mode == "GUIDED_NOGPS"


@pytest.mark.parametrize("sim_link", [("--signing-key", KEY.hex())], indirect=True)
def test_signed_link_with_the_sim(sim_link):
    link, proc = sim_link
    seq = EngageSequence(link)
    fly_real_time(link, seq, 3.0, attitude_command(thrust=HOVER, level=HOVER))
    assert seq.engaged, seq.reason
    assert link.counters.signing_rejects == 0
    link.close()
    stopped = stop_sim(proc)
    assert "rejected_unsigned=0" in stopped and "rejected_bad_signature=0" in stopped


def test_unsigned_link_is_refused_by_a_keyed_sim():
    link = MavLink("udpin:127.0.0.1:0")  # no key
    proc = start_sim(link.local_address[1], "--signing-key", KEY.hex())
    try:
        seq = EngageSequence(link)
        fly_real_time(link, seq, 2.5, attitude_command(thrust=HOVER, level=HOVER))
        # Without a key the link cannot check signatures, so it hears the vehicle; the
        # vehicle, though, drops every unsigned command and set-point.
        assert link.vehicle is not None
        assert not seq.engaged
        assert not link.status.armed
    finally:
        link.close()
        stopped = stop_sim(proc)
    fields = dict(f.split("=", 1) for f in stopped.split()[2:] if "=" in f)
    assert int(fields["rejected_unsigned"]) > 0
    assert int(fields["setpoints_accepted"]) == 0


def test_sim_killed_is_noticed_within_3_s(sim_link):
    link, proc = sim_link
    fly_real_time(link, None, 1.2, attitude_command(thrust=HOVER, level=HOVER))
    assert link.vehicle is not None and not link.status.link_lost
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5)
    t_kill = time.monotonic()
    while not link.status.link_lost and time.monotonic() - t_kill < 5.0:
        link.poll(time.monotonic())
        time.sleep(0.01)
    assert link.status.link_lost
    assert time.monotonic() - t_kill <= 3.0 + 0.1
