"""Start `morphlink serve` and `morphlink-sitl --lockstep` from
MORPHLINK_BIN_DIR on free ports (serve binds port 0 and prints LISTEN
lines), and connect a pymavlink ground station."""
import os
import subprocess
import time

os.environ["MAVLINK20"] = "1"  # before mavutil: no v1→v2 relink

import pytest
from pymavlink import mavutil

BIN = os.environ.get("MORPHLINK_BIN_DIR", "target/release")
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Vehicle:
    def __init__(self, tmp, extra=()):
        self.tmp = tmp
        self.extra = list(extra)
        self.start()

    def start(self):
        self.serve = subprocess.Popen(
            [os.path.join(BIN, "morphlink"), "serve", "--gcs", "udpin:127.0.0.1:0",
             "--fc", "udpin:127.0.0.1:0", *self.extra],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        addrs = {}
        for _ in range(2):
            f = self.serve.stdout.readline().split()
            assert f[0] == "LISTEN", f
            addrs[f[1]] = f[3]
        self.addrs = addrs
        self.sitl = subprocess.Popen(
            [os.path.join(BIN, "morphlink-sitl"), "--fc", "udpout:" + addrs["fc"], "--lockstep",
             "--truth-log", str(self.tmp / "truth.csv")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.m = mavutil.mavlink_connection("udpout:" + addrs["gcs"], source_system=255)
        self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert self.m.wait_heartbeat(timeout=10) is not None

    def stop(self):
        for p in (self.sitl, self.serve):
            p.kill()
            p.wait()
        self.m.close()

    def restart(self):
        self.stop()
        self.start()


@pytest.fixture
def vehicle(tmp_path):
    v = Vehicle(tmp_path, ["--params", str(tmp_path / "params.toml"),
                           "--flight-log", str(tmp_path / "flight.csv")])
    yield v
    v.stop()


def wait(m, types, timeout, cond=lambda msg: True):
    """The next message of `types` meeting `cond`, or fail after timeout.
    Sends our HEARTBEAT every second meanwhile, as a ground station does:
    the vehicle forgets a peer silent for 10 s (LNK_PEER_TMO)."""
    deadline = time.time() + timeout
    beat = time.time()
    while time.time() < deadline:
        if time.time() - beat >= 1:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            beat = time.time()
        msg = m.recv_match(type=types, blocking=True, timeout=0.5)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {types} within {timeout} s")


def drain(m):
    """Read and drop everything already queued on `m`'s socket.

    A connection not read for a while has a full kernel receive buffer (the
    service streams telemetry at about 80 frames/s): a reply arriving then is dropped by
    the kernel before the script ever sees it. Drain before a request whose
    single reply matters."""
    while m.recv_msg() is not None:
        pass
