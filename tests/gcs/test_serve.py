"""Ground-station view of `morphlink serve` through pymavlink."""
import json
import math
import os

from pymavlink import mavutil

from conftest import REPO, drain, wait

L = mavutil.mavlink


def command(m, cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait(m, "COMMAND_ACK", 10, lambda a: a.command == cmd).result


def test_heartbeat_identifies_a_quadrotor(vehicle):
    m = vehicle.m
    hb = wait(m, "HEARTBEAT", 5, lambda h: m.target_system == 1)
    assert hb.type == L.MAV_TYPE_QUADROTOR
    assert hb.autopilot != L.MAV_AUTOPILOT_INVALID
    assert m.target_system == 1


def test_autopilot_version_and_unsupported_command(vehicle):
    m = vehicle.m
    assert command(m, L.MAV_CMD_REQUEST_MESSAGE, 148) == L.MAV_RESULT_ACCEPTED
    v = wait(m, "AUTOPILOT_VERSION", 5)
    for bit in (L.MAV_PROTOCOL_CAPABILITY_MISSION_INT, L.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                L.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, L.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert v.capabilities & bit
    assert command(m, L.MAV_CMD_DO_SET_SERVO, 1, 1500) == L.MAV_RESULT_UNSUPPORTED


def test_params_set_and_persisted_across_restart(vehicle):
    m = vehicle.m
    m.mav.param_request_list_send(1, 1)
    names = set()
    first = wait(m, "PARAM_VALUE", 5)
    names.add(first.param_id)
    while len(names) < first.param_count:
        names.add(wait(m, "PARAM_VALUE", 5).param_id)
    assert {"PLN_MU_R", "MPC_MODE", "FS_GCS_TIMEOUT"} <= names
    m.mav.param_set_send(1, 1, b"PLN_MU_L", 2.5, L.MAV_PARAM_TYPE_REAL32)
    assert wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "PLN_MU_L").param_value == 2.5
    # A NaN is refused: the old value comes back.
    m.mav.param_set_send(1, 1, b"PLN_MU_L", float("nan"), L.MAV_PARAM_TYPE_REAL32)
    assert wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "PLN_MU_L").param_value == 2.5
    vehicle.restart()
    m = vehicle.m
    m.mav.param_request_read_send(1, 1, b"PLN_MU_L", -1)
    assert wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "PLN_MU_L").param_value == 2.5


def load_plan(name):
    """Items of a QGC .plan: (seq, frame, command, params1-4, x, y, z)."""
    with open(os.path.join(REPO, "mission", name)) as f:
        plan = json.load(f)
    home = plan["mission"]["plannedHomePosition"]
    items = [(0, L.MAV_FRAME_GLOBAL, L.MAV_CMD_NAV_WAYPOINT, [0, 0, 0, 0], home[0], home[1], home[2])]
    for it in plan["mission"]["items"]:
        p = [float("nan") if v is None else v for v in it["params"]]
        items.append((len(items), it["frame"], it["command"], p[:4], p[4], p[5], p[6]))
    return items


def local_ned(item):
    """An item's position in local NED about the plan's home (item 0), m:
    the shipped files are MAV_FRAME_GLOBAL_RELATIVE_ALT; the projection is
    the service's (PX4's azimuthal equidistant, src/mission/geo.rs)."""
    seq, frame, cmd, p, x, y, z = item
    if frame == L.MAV_FRAME_LOCAL_NED:
        return (x, y, z)
    r = 6371000.0
    lat0, lon0 = math.radians(HOME[0]), math.radians(HOME[1])
    lat, dlon = math.radians(x), math.radians(y) - lon0
    c = math.acos(max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat)
                                + math.cos(lat0) * math.cos(lat) * math.cos(dlon))))
    k = c / math.sin(c) if c > 1e-12 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon)) * r
    east = k * math.cos(lat) * math.sin(dlon) * r
    return (north, east, -z)


HOME = (47.397742, 8.545594, 488.0)


def upload(m, items, timeout=300):
    m.mav.mission_count_send(1, 1, len(items), L.MAV_MISSION_TYPE_MISSION)
    texts = []
    while True:
        msg = wait(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"], timeout)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.get_type() == "MISSION_ACK":
            return msg.type, texts
        else:
            send_item(m, items[msg.seq])


def wire_scale(frame):
    """MISSION_ITEM_INT x/y scaling: degE7 for global frames, plain for
    MISSION frame, 1e4 for local frames."""
    return 1e7 if frame in (0, 3, 5, 6) else (1.0 if frame == 2 else 1e4)


def send_item(m, item):
    seq, frame, cmd, p, x, y, z = item
    scale = wire_scale(frame)
    m.mav.mission_item_int_send(1, 1, seq, frame, cmd, int(seq == 0), 1, *p,
                                int(round(x * scale)), int(round(y * scale)), z,
                                L.MAV_MISSION_TYPE_MISSION)


def download(m):
    drain(m)
    m.mav.mission_request_list_send(1, 1, L.MAV_MISSION_TYPE_MISSION)
    n = wait(m, "MISSION_COUNT", 5).count
    out = []
    for s in range(n):
        m.mav.mission_request_int_send(1, 1, s, L.MAV_MISSION_TYPE_MISSION)
        out.append(wait(m, "MISSION_ITEM_INT", 5, lambda i: i.seq == s))
    m.mav.mission_ack_send(1, 1, L.MAV_MISSION_ACCEPTED, L.MAV_MISSION_TYPE_MISSION)
    return out


def same(a, b):
    return (a is None and b is None) or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-6 * max(1, abs(a))


def assert_same_mission(back, good):
    """A download equals the uploaded items, item by item."""
    assert len(back) == len(good)
    for got, (seq, frame, cmd, p, x, y, z) in zip(back, good):
        scale = wire_scale(frame)
        assert (got.seq, got.frame, got.command) == (seq, frame, cmd)
        for g, w in zip([got.param1, got.param2, got.param3, got.param4], p):
            assert same(g, w), (seq, g, w)
        assert got.x == int(round(x * scale)) and got.y == int(round(y * scale))
        assert same(got.z, z)


def follow_flight(m):
    """MISSION_ITEM_REACHED seqs and STATUSTEXTs until landed (or a failsafe)."""
    reached, texts = [], []
    while True:
        msg = wait(m, ["MISSION_ITEM_REACHED", "STATUSTEXT"], 600)
        if msg.get_type() == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
            continue
        texts.append(msg.text)
        if "Landed: disarmed" in msg.text or "Failsafe" in msg.text:
            return reached, texts


def test_round_trip_and_atomic_refusal(vehicle):
    m = vehicle.m
    good = load_plan("paper_corridor.plan")
    result, texts = upload(m, good)
    assert result == L.MAV_MISSION_ACCEPTED, texts
    summary = wait(m, "STATUSTEXT", 10, lambda t: t.text.startswith("legs "))
    assert "planned in" in summary.text
    result, texts = upload(m, load_plan("paper_corridor_2s.plan"))
    assert result != L.MAV_MISSION_ACCEPTED
    assert any("refused" in t for t in texts), texts
    assert_same_mission(download(m), good)


def test_too_many_items_refused(vehicle):
    m = vehicle.m
    m.mav.mission_count_send(1, 1, 60000, L.MAV_MISSION_TYPE_MISSION)
    ack = wait(m, "MISSION_ACK", 10)
    assert ack.type == L.MAV_MISSION_NO_SPACE


def test_refusals_name_the_item_and_keep_the_old_mission(vehicle):
    m = vehicle.m
    good = load_plan("paper_corridor.plan")
    assert upload(m, good)[0] == L.MAV_MISSION_ACCEPTED
    # Corridor narrower than the shortest arm: refused on the corridor's param1.
    result, texts = upload(m, load_plan("too_narrow.plan"))
    assert result == L.MAV_MISSION_INVALID_PARAM1, texts
    assert any("item 3" in t for t in texts), texts
    # A NaN altitude on a waypoint: refused, the item named.
    bad = list(good)
    seq, frame, cmd, p, x, y, z = bad[2]
    bad[2] = (seq, frame, cmd, p, x, y, float("nan"))
    result, texts = upload(m, bad)
    assert result not in (L.MAV_MISSION_ACCEPTED,), texts
    assert any("item 2" in t for t in texts), texts
    assert len(download(m)) == len(good)


def test_unknown_command_is_unsupported(vehicle):
    m = vehicle.m
    m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = wait(m, "COMMAND_ACK", 10, lambda a: a.command == 31999)
    assert ack.result == L.MAV_RESULT_UNSUPPORTED


def test_out_of_sequence_item_is_asked_again(vehicle):
    m = vehicle.m
    items = load_plan("paper_corridor.plan")
    m.mav.mission_count_send(1, 1, len(items), L.MAV_MISSION_TYPE_MISSION)
    assert wait(m, "MISSION_REQUEST_INT", 10).seq == 0
    send_item(m, items[3])
    assert wait(m, "MISSION_REQUEST_INT", 10).seq == 0


def read_param(m, name, tries=3):
    # Ground stations re-ask a parameter that did not come back (QGC, MAVProxy
    # do). A connection left unread overflows its socket buffer with
    # telemetry and the kernel drops a reply arriving then: drain first.
    for _ in range(tries):
        drain(m)
        m.mav.param_request_read_send(1, 1, name.encode(), -1)
        msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        while msg is not None and msg.param_id != name:
            msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        if msg is not None:
            return msg.param_value
    raise AssertionError(f"{name} not answered after {tries} requests")


def test_two_ground_stations_at_once(vehicle):
    from pymavlink import mavutil as mu
    a = vehicle.m
    b = mu.mavlink_connection("udpout:%s:%d" % a.destination_addr, source_system=254)
    try:
        b.mav.heartbeat_send(L.MAV_TYPE_GCS, L.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert b.wait_heartbeat(timeout=10) is not None
        assert read_param(b, "MPC_MODE") == 0
        assert read_param(a, "PLN_DEGREE") == 11
        assert wait(b, "HEARTBEAT", 5).type == L.MAV_TYPE_QUADROTOR
    finally:
        b.close()


def test_paper_mission_flown_end_to_end(vehicle):
    import csv
    m = vehicle.m
    good = load_plan("paper_corridor.plan")
    assert upload(m, good)[0] == L.MAV_MISSION_ACCEPTED
    assert command(m, L.MAV_CMD_COMPONENT_ARM_DISARM, 1) == L.MAV_RESULT_ACCEPTED
    assert command(m, L.MAV_CMD_MISSION_START) == L.MAV_RESULT_ACCEPTED
    reached, texts = follow_flight(m)
    assert texts[-1] == "Landed: disarmed", texts
    assert reached == [s for s, f, c, *_ in good if c == L.MAV_CMD_NAV_WAYPOINT and s > 0]
    hb = wait(m, "HEARTBEAT", 5)
    assert not hb.base_mode & L.MAV_MODE_FLAG_SAFETY_ARMED
    # Truth: the corridor leg (item 3 → item 5) keeps D − |offset| − arm ≥ 0.
    with open(vehicle.tmp / "truth.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("arm") not in (None, "")]
    pos = [(float(r["x"]), float(r["y"]), float(r["z"])) for r in rows]
    assert good[0][4:7] == HOME
    a, b = local_ned(good[3]), local_ned(good[5])
    d_phys = good[4][3][1]
    ia = min(range(len(pos)), key=lambda i: math.dist(pos[i], a))
    ib = min(range(len(pos)), key=lambda i: math.dist(pos[i], b))
    assert math.dist(pos[ia], a) < 0.15 and math.dist(pos[ib], b) < 0.15
    u = [(b[k] - a[k]) / math.dist(a, b) for k in range(3)]
    clearance = min(
        d_phys - math.sqrt(sum((p[k] - a[k] - sum((p[j] - a[j]) * u[j] for j in range(3)) * u[k]) ** 2
                               for k in range(3))) - float(rows[i]["arm"])
        for i, p in zip(range(ia, ib + 1), pos[ia:ib + 1]))
    assert clearance >= 0.0, clearance
    # Truth against the plan flown: the service's flight log gives the
    # reference at every control step (FC time), the truth log the state.
    truth = {round(float(r["t"]) * 1000): r for r in rows}
    with open(vehicle.tmp / "flight.csv") as f:
        steps = [r for r in csv.DictReader(f) if r["mode"] == "3"]
    assert len(steps) > 250 * 14, len(steps)
    xy = max(math.hypot(float(truth[round(float(st["t"]) * 1000)]["x"]) - float(st["x_ref"]),
                        float(truth[round(float(st["t"]) * 1000)]["y"]) - float(st["y_ref"]))
             for st in steps)
    assert xy <= 0.02, xy


def test_a_refused_request_is_told_once_however_often_it_is_retried(vehicle):
    """MAVProxy re-sends its FILE_TRANSFER_PROTOCOL requests every 2 s after
    connecting; each is refused (FTP would reach the FC), and the sender is
    told once, not at every retry. Another refused message is told once too.
    A REQUEST_MESSAGE after each is a fence: answered, every time.

    The retries are a vehicle HEARTBEAT apart, read all the while. This test
    once slept between them without reading: the service's telemetry (about
    100 datagrams a second) filled the script's 208 KiB UDP receive buffer,
    and the kernel dropped the fence's COMMAND_ACK on arrival (the socket's
    drop count in /proc/net/udp rose by exactly those frames); the service
    had sent it. A ground station reads its socket continuously."""
    m = vehicle.m
    texts = []

    def fence():
        # A command's ACK: any text about the frames sent before it came
        # first (one link, one sender, handled in order).
        m.mav.command_long_send(1, 1, L.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)

        def text_or_ack(msg):
            if msg.get_type() == "STATUSTEXT":  # chunks of one text share an id
                if texts and msg.id and texts[-1][0] == msg.id:
                    texts[-1][1] += msg.text
                else:
                    texts.append([msg.id, msg.text])
                return False
            return msg.command == L.MAV_CMD_REQUEST_MESSAGE
        wait(m, ["STATUSTEXT", "COMMAND_ACK"], 10, text_or_ack)

    ftp = lambda t: t[1].startswith("FILE_TRANSFER_PROTOCOL to component 1 refused")
    for k in range(5):
        if k:
            wait(m, "HEARTBEAT", 5)  # a retry a while later, reading meanwhile
        m.mav.file_transfer_protocol_send(0, 1, 1, [0] * 251)
        fence()
        assert len([t for t in texts if ftp(t)]) == 1, (k, texts)
    m.mav.set_position_target_local_ned_send(0, 1, 1, L.MAV_FRAME_LOCAL_NED, 0, *[0.0] * 11)
    m.mav.set_position_target_local_ned_send(0, 1, 1, L.MAV_FRAME_LOCAL_NED, 0, *[0.0] * 11)
    fence()
    setpoint = [t for t in texts if t[1].startswith("SET_POSITION_TARGET_LOCAL_NED to component 1 refused")]
    assert len(setpoint) == 1, texts
    assert len([t for t in texts if ftp(t)]) == 1, texts
