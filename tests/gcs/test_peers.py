"""Two ground stations at once: why a PARAM_VALUE reply looked lost, and that
it is not once the cause is handled."""
import time

from pymavlink import mavutil

from conftest import drain

L = mavutil.mavlink


def udp_drops(m):
    """Datagrams the kernel dropped for `m`'s socket (full receive buffer)."""
    port = m.port.getsockname()[1]
    with open("/proc/net/udp") as f:
        for line in f:
            fields = line.split()
            if fields[1].endswith(":%04X" % port):
                return int(fields[-1])
    raise AssertionError(f"socket of port {port} not in /proc/net/udp")


def ask_once(m, name):
    m.mav.param_request_read_send(1, 1, name.encode(), -1)
    deadline = time.time() + 2
    while time.time() < deadline:
        msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None and msg.param_id == name:
            return msg.param_value
    return None


def test_idle_peer_overflows_its_socket_and_is_answered_once_drained(vehicle):
    a = vehicle.m
    b = mavutil.mavlink_connection("udpout:%s:%d" % a.destination_addr, source_system=254)
    try:
        b.mav.heartbeat_send(L.MAV_TYPE_GCS, L.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert b.wait_heartbeat(timeout=10) is not None
        # While b talks, a is not read: the service's telemetry (about 80
        # frames/s to every peer at the default TEL_RATE_HZ) fills a's kernel
        # buffer and the kernel drops what comes next — a reply to a
        # included. The service sent it.
        before = udp_drops(a)
        deadline = time.time() + 30
        while udp_drops(a) == before:
            assert time.time() < deadline, "the idle socket did not overflow within 30 s"
            time.sleep(0.1)
        # Drained first, every single request is answered, on both peers.
        for _ in range(5):
            drain(a)
            assert ask_once(a, "PLN_DEGREE") == 11
            drain(b)
            assert ask_once(b, "MPC_MODE") == 0
            time.sleep(0.5)
    finally:
        b.close()
