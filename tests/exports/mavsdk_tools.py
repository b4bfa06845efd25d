"""MAVSDK (pip mavsdk >= 4, the native binding) as the third-party reader of QGroundControl .plan files.

mission_raw.import_qgroundcontrol_mission needs a System, and MAVSDK only makes one for a vehicle it has
heard: a pymavlink thread sends PX4 heartbeats to MAVSDK's UDP port on 127.0.0.1 until the test is done.
"""

from __future__ import annotations

import socket
import threading
from contextlib import contextmanager

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw import MissionRaw
from pymavlink import mavutil

DISCOVERY_TIMEOUT_S = 20.0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def mission_importer():
    """Yields MAVSDK's MissionRaw plugin for a heartbeat-only fake PX4 vehicle on the loopback."""
    port = _free_udp_port()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    stop = threading.Event()
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)

    def heartbeats():
        while not stop.is_set():
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
            stop.wait(0.2)

    thread = threading.Thread(target=heartbeats, daemon=True)
    thread.start()
    try:
        system = mavsdk.first_autopilot(DISCOVERY_TIMEOUT_S)
        assert system is not None, "MAVSDK did not discover the heartbeat vehicle on the loopback"
        yield MissionRaw(system)
    finally:
        stop.set()
        thread.join()
        conn.close()
