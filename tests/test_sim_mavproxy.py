"""MAVProxy routes between `flypend-sim` and a ground station: telemetry out, commands
and set-points in. Skipped only when MAVProxy is not installed
(`pip install --no-deps MAVProxy pyserial`: its core needs only pyserial, numpy, pymavlink).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest
from test_sim_harness import Client, engage_offboard, free_udp_port, mavlink, start_sim

from vehicle_sim.px4 import px4_custom_mode

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(
        importlib.util.find_spec("MAVProxy") is None,
        reason="needs MAVProxy: `pip install --no-deps MAVProxy==1.8.75`",
    ),
]


def test_mavproxy_routes_sim_and_client(tmp_path):
    to_proxy, to_client = free_udp_port(), free_udp_port()
    client = Client(to_client)
    proxy = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{to_proxy}",
            f"--out=udpout:127.0.0.1:{to_client}",
            "--daemon",
            "--non-interactive",
            "--default-modules=",
            "--streamrate=-1",
            f"--state-basedir={tmp_path}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
    )
    sim = None
    try:
        sim = start_sim(
            "--latency", "ideal", n_clients=0, extra_mavlink=[f"udpout:127.0.0.1:{to_proxy}"]
        )
        hb = client.wait_for("HEARTBEAT", 20.0, pred=lambda m: m.get_srcSystem() == 1)
        assert hb is not None, "no vehicle HEARTBEAT through MAVProxy"
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert client.wait_for("LOCAL_POSITION_NED", 3.0) is not None
        stream = client.streamer(50.0, thrust=0.6)
        engage_offboard(client, stream)  # commands and their ACKs cross the proxy
        assert client.pump(3.0, until=lambda: "sim: physics released" in client.texts, every=stream)
        hb = client.wait_for("HEARTBEAT", 3.0, pred=lambda m: m.get_srcSystem() == 1, every=stream)
        assert hb.custom_mode == px4_custom_mode(6)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        sent = stream.state["sent"]
    finally:
        summary = sim.stop_and_summary() if sim is not None else {}
        proxy.terminate()
        try:
            proxy_out = proxy.communicate(timeout=10)[0]
        except subprocess.TimeoutExpired:
            proxy.kill()
            proxy_out = proxy.communicate()[0]
        client.close()
    # MAVProxy saw the vehicle too (its console prints what it forwards)
    assert "Detected vehicle 1:1" in proxy_out
    assert summary["setpoints_accepted"] >= sent - 5  # the last few may be in flight at stop
    assert summary["setpoints_rejected"] == 0
