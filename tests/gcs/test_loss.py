"""The mission protocol over a lossy link: 20 % of the datagrams lost in each
direction (seeded relay), a ground station retrying as the spec says."""
import time

from pymavlink import mavutil

from conftest import wait
from lossy import LossyRelay
from test_serve import assert_same_mission, download, load_plan, send_item

L = mavutil.mavlink

# The spec's (and QGC's) timeouts: 1500 ms for the first answer, 250 ms per
# item, 5 retries.
FIRST_TIMEOUT = 1.5
ITEM_TIMEOUT = 0.25
RETRIES = 5
# The final ACK comes only after the service has planned the mission, which
# takes longer than a spec ground station waits for an item; the client
# keeps re-sending its last item (the service answers a repeat with the ACK
# if that was lost) for up to this long.
PLAN_PATIENCE = 120.0

MISSION_REPLIES = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]


def next_reply(m, timeout):
    deadline = time.time() + timeout
    while True:
        left = deadline - time.time()
        if left <= 0:
            return None
        msg = m.recv_match(type=MISSION_REPLIES, blocking=True, timeout=left)
        if msg is not None:
            return msg


def retrying_upload(m, items):
    """Upload with the ground-station side of the spec's retries: the count
    re-sent while no request comes, the last item re-sent while nothing
    follows it. Returns (final ACK type, number of re-sends)."""
    resends = 0
    last = None  # the last item sent, re-sent on silence
    tries = 0
    m.mav.mission_count_send(1, 1, len(items), L.MAV_MISSION_TYPE_MISSION)
    started = time.time()
    while True:
        if last is None:
            timeout = FIRST_TIMEOUT
        elif last == len(items) - 1:
            timeout = FIRST_TIMEOUT
        else:
            timeout = ITEM_TIMEOUT
        msg = next_reply(m, timeout)
        if msg is None:
            waiting_for_plan = last == len(items) - 1 and time.time() - started < PLAN_PATIENCE
            tries += 1
            if tries > RETRIES and not waiting_for_plan:
                raise AssertionError(f"upload gave up after item {last}, {resends} re-sends")
            resends += 1
            if last is None:
                m.mav.mission_count_send(1, 1, len(items), L.MAV_MISSION_TYPE_MISSION)
            else:
                send_item(m, items[last])
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type, resends
        tries = 0
        last = msg.seq
        send_item(m, items[msg.seq])


def test_upload_through_20_percent_loss_both_ways(vehicle):
    direct = vehicle.m
    relay = LossyRelay(direct.destination_addr, loss=0.2, seed=8)
    lossy = mavutil.mavlink_connection("udpout:" + relay.address, source_system=250)
    try:
        # Heartbeats are lost too: keep sending until one comes back.
        deadline = time.time() + 20
        while lossy.wait_heartbeat(timeout=0.5) is None:
            assert time.time() < deadline, "no heartbeat through the relay"
            lossy.mav.heartbeat_send(L.MAV_TYPE_GCS, L.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        good = load_plan("paper_corridor.plan")
        result, resends = retrying_upload(lossy, good)
        assert result == L.MAV_MISSION_ACCEPTED, result
        up, down = relay.mission_counts["up"], relay.mission_counts["down"]
        # The seed does lose mission messages both ways (the test would be
        # void otherwise).
        assert up[1] > 0 and down[1] > 0, (up, down)
        print(f"mission datagrams up {up}, down {down} (sent, dropped); {resends} re-sends")
        # Read back on the loss-free link: the mission is the one uploaded.
        assert_same_mission(download(direct), good)
    finally:
        lossy.close()
        relay.close()


def test_seeded_relay_drops_the_same_mission_datagrams():
    """Same seed, same drop pattern; another seed, another one."""
    a, b, c = (LossyRelay(("127.0.0.1", 9), 0.2, s) for s in (7, 7, 8))
    try:
        frame = bytes([0xFD, 0, 0, 0, 0, 1, 1, 73, 0, 0])  # a MISSION_ITEM_INT header
        pattern = [[r._drop("up", frame) for _ in range(200)] for r in (a, b, c)]
        assert pattern[0] == pattern[1]
        assert pattern[0] != pattern[2]
        assert 20 < sum(pattern[0]) < 60  # about 20 % of 200
        other = bytes([0xFD, 0, 0, 0, 0, 1, 1, 30, 0, 0])  # ATTITUDE: its own stream
        d = LossyRelay(("127.0.0.1", 9), 0.2, 7)
        try:
            for _ in range(37):
                d._drop("up", other)
            assert [d._drop("up", frame) for _ in range(200)] == pattern[0]
        finally:
            d.close()
    finally:
        for r in (a, b, c):
            r.close()
