"""Every mode request a ground station can send (DO_SET_MODE, the SET_MODE
message, DO_SET_STANDARD_MODE) and the mode the HEARTBEAT shows after it;
refusals with their reasons; AVAILABLE_MODES / CURRENT_MODE; mission state."""
from pymavlink import mavutil

from conftest import drain, wait

L = mavutil.mavlink
CUSTOM = L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def px4(main, sub=0):
    return main << 16 | sub << 24


LOITER, TAKEOFF, MISSION, RTL, LAND = (px4(4, s) for s in (3, 2, 4, 5, 6))


def command(m, cmd, *p, modes=None):
    """COMMAND_LONG: the ACK's result and the STATUSTEXTs before it; the
    modes of the HEARTBEATs before it go to `modes`."""
    beat(m)
    drain(m)
    p = list(p) + [0.0] * (7 - len(p))
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    texts = []
    while True:
        msg = wait(m, ["COMMAND_ACK", "STATUSTEXT", "HEARTBEAT"], 10)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.get_type() == "HEARTBEAT":
            if modes is not None:
                modes.append(msg.custom_mode)
        elif msg.command == cmd:
            return msg.result, texts


def beat(m):
    """A GCS HEARTBEAT (without them the vehicle reports the GCS lost)."""
    m.mav.heartbeat_send(L.MAV_TYPE_GCS, L.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def mode_after(m):
    """custom_mode of the vehicle's next HEARTBEAT."""
    return wait(m, "HEARTBEAT", 5, lambda h: h.get_srcComponent() == 1).custom_mode


def wait_mode(m, custom_mode, timeout=30):
    wait(m, "HEARTBEAT", timeout, lambda h: h.get_srcComponent() == 1 and h.custom_mode == custom_mode)


def test_each_mode_request_is_performed_or_refused_with_a_reason(vehicle):
    m = vehicle.m
    hb = wait(m, "HEARTBEAT", 5)
    assert hb.autopilot == L.MAV_AUTOPILOT_PX4 and hb.custom_mode == LOITER
    assert hb.system_status == L.MAV_STATE_STANDBY
    wait(m, "SYS_STATUS", 10, lambda s: s.onboard_control_sensors_health & L.MAV_SYS_STATUS_PREARM_CHECK)

    # Refusals: unknown, unavailable, not custom, not a number, not now.
    for p, result, why in [
        ((CUSTOM, 9, 0), L.MAV_RESULT_UNSUPPORTED, "not a PX4 mode"),
        ((CUSTOM, 3, 0), L.MAV_RESULT_UNSUPPORTED, "POSCTL is not available"),
        ((CUSTOM, 6, 0), L.MAV_RESULT_UNSUPPORTED, "OFFBOARD is not available"),
        ((0, 4, 4), L.MAV_RESULT_UNSUPPORTED, "base mode 0 asks for no mode"),
        ((CUSTOM, float("nan"), 4), L.MAV_RESULT_DENIED, "NaN"),
        ((CUSTOM, -4, 4), L.MAV_RESULT_DENIED, "outside [0, 255]"),
        ((CUSTOM, 4, 4), L.MAV_RESULT_DENIED, "no mission plan"),
        ((CUSTOM, 4, 6), L.MAV_RESULT_DENIED, "not in flight"),
        ((CUSTOM, 4, 2), L.MAV_RESULT_DENIED, "not armed"),
    ]:
        res, texts = command(m, L.MAV_CMD_DO_SET_MODE, *p)
        assert res == result, (p, res, texts)
        assert why in "".join(texts), (p, texts)  # long texts come in chunks
        assert mode_after(m) == LOITER
    # The mode it is in: accepted, nothing changes.
    assert command(m, L.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 3)[0] == L.MAV_RESULT_ACCEPTED

    # AVAILABLE_MODES, all five, and CURRENT_MODE.
    drain(m)
    assert command(m, L.MAV_CMD_REQUEST_MESSAGE, 435, 0)[0] == L.MAV_RESULT_ACCEPTED
    modes = [wait(m, "AVAILABLE_MODES", 5) for _ in range(5)]
    assert sorted(a.custom_mode for a in modes) == sorted([LOITER, TAKEOFF, MISSION, RTL, LAND])
    assert {a.mode_name for a in modes} >= {"AUTO.MISSION", "AUTO.RTL"}
    assert wait(m, "CURRENT_MODE", 5).custom_mode == LOITER

    # Arm, then take off through the standard mode (DO_SET_STANDARD_MODE).
    assert command(m, L.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == L.MAV_RESULT_ACCEPTED
    before_ack = []
    res, _ = command(m, L.MAV_CMD_DO_SET_STANDARD_MODE, L.MAV_STANDARD_MODE_TAKEOFF, modes=before_ack)
    assert res == L.MAV_RESULT_ACCEPTED
    # Performed before the ACK: the HEARTBEAT announcing it came first.
    assert before_ack[-1:] == [TAKEOFF], before_ack
    wait_mode(m, LOITER)  # hover at TKO_ALT
    beat(m)
    wait(m, "HEARTBEAT", 5, lambda h: h.system_status == L.MAV_STATE_ACTIVE)
    assert command(m, L.MAV_CMD_DO_SET_STANDARD_MODE, L.MAV_STANDARD_MODE_ORBIT)[0] == L.MAV_RESULT_FAILED

    # The SET_MODE message (no ACK): RTL, then LAND, seen in the HEARTBEAT.
    beat(m)
    m.mav.set_mode_send(1, CUSTOM, RTL)
    wait_mode(m, RTL, 10)
    m.mav.set_mode_send(1, CUSTOM, LAND)
    wait_mode(m, LAND, 10)
    wait(m, "HEARTBEAT", 60, lambda h: not h.base_mode & L.MAV_MODE_FLAG_SAFETY_ARMED)
    assert mode_after(m) == LOITER
    # MISSION_CURRENT says there is no mission.
    assert wait(m, "MISSION_CURRENT", 5).mission_state == L.MISSION_STATE_NO_MISSION


def find(obs, start, types, cond=lambda msg: True, timeout=30):
    """Index in `obs.log` of the first message from `start` on of `types`
    meeting `cond`, waiting up to `timeout` s for it to arrive."""
    types = [types] if isinstance(types, str) else types
    at = [start]

    def seen():
        while at[0] < len(obs.log):
            msg = obs.log[at[0]]
            if msg.get_type() in types and cond(msg):
                return True
            at[0] += 1
        return False

    obs.wait(f"{types} from message {start}", seen, timeout)
    return at[0]


def mark(obs):
    with obs.cond:
        return len(obs.log)


def request(obs, cmd, *p):
    """COMMAND_LONG through `obs`: (log index before it was sent, index of
    its COMMAND_ACK, the result, the STATUSTEXTs between joined)."""
    i = mark(obs)
    p = list(p) + [0.0] * (7 - len(p))
    obs.send(lambda mav: mav.command_long_send(1, 1, cmd, 0, *p))
    j = find(obs, i, "COMMAND_ACK", lambda a: a.command == cmd, 10)
    return i, j, obs.log[j].result, texts(obs, i, j)


def texts(obs, i, j):
    return "".join(msg.text for msg in obs.log[i:j] if msg.get_type() == "STATUSTEXT")


def is_vehicle_beat(msg):
    return msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1


def modes(obs, i, j):
    """custom_mode of the vehicle's HEARTBEATs in obs.log[i:j], each run once."""
    out = []
    for msg in obs.log[i:j]:
        if is_vehicle_beat(msg) and out[-1:] != [msg.custom_mode]:
            out.append(msg.custom_mode)
    return out


def reached(obs, i, j):
    return [msg.seq for msg in obs.log[i:j] if msg.get_type() == "MISSION_ITEM_REACHED"]


def test_base_mode_only_requests_mean_what_they_mean_to_px4(vehicle):
    """PX4's commander reads a base mode without CUSTOM_MODE_ENABLED (and
    main mode AUTO with no sub mode) as AUTO.MISSION: MAVProxy's `mode 4`
    sends DO_SET_MODE base 4, params 2 and 3 zero. Each form is performed
    (the HEARTBEATs show AUTO.MISSION, the mission flown to its NAV_LAND)
    or refused with PX4's mode name.

    The lockstep SITL flies the paper mission in about 2 s of wall time, so
    every check reads the Observer's full log of what the vehicle sent, in
    order (nothing is dropped while waiting), and the in-mission request is
    made during a 60 s rest at the last waypoint: a state that cannot end
    within the request's round trip."""
    from test_real_gcs import Observer
    from test_serve import load_plan, upload

    m = vehicle.m
    wait(m, "SYS_STATUS", 10, lambda s: s.onboard_control_sensors_health & L.MAV_SYS_STATUS_PREARM_CHECK)
    AUTO = L.MAV_MODE_FLAG_AUTO_ENABLED
    MANUAL = L.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    SET_MODE = L.MAV_CMD_DO_SET_MODE
    obs = Observer(m)
    try:
        for p, result, why in [
            ((MANUAL,), L.MAV_RESULT_UNSUPPORTED, "MANUAL is not available"),
            ((MANUAL | L.MAV_MODE_FLAG_STABILIZE_ENABLED,), L.MAV_RESULT_UNSUPPORTED,
             "STABILIZED is not available"),
            ((MANUAL | L.MAV_MODE_FLAG_GUIDED_ENABLED,), L.MAV_RESULT_UNSUPPORTED, "POSCTL is not available"),
            ((L.MAV_MODE_FLAG_SAFETY_ARMED, 4, 4), L.MAV_RESULT_UNSUPPORTED, "asks for no mode"),
            # Decoded as AUTO.MISSION: refused for the mission's own reason.
            ((AUTO,), L.MAV_RESULT_DENIED, "no mission plan"),
            ((CUSTOM, 4, 0), L.MAV_RESULT_DENIED, "no mission plan"),
        ]:
            i, j, res, said = request(obs, SET_MODE, *p)
            assert res == result and why in said, (p, res, said)
            # Up to the vehicle's first HEARTBEAT after the ACK: still Hold.
            k = find(obs, j, "HEARTBEAT", is_vehicle_beat, 5)
            assert modes(obs, i, k + 1) == [LOITER], (p, modes(obs, i, k + 1))
        # The SET_MODE message (no ACK): MAV_MODE_AUTO_ARMED is AUTO.MISSION.
        i = mark(obs)
        obs.send(lambda mav: mav.set_mode_send(1, L.MAV_MODE_AUTO_ARMED, 0))
        j = find(obs, i, "STATUSTEXT", lambda t: "no mission plan" in t.text, 10)
        assert modes(obs, i, find(obs, j, "HEARTBEAT", is_vehicle_beat, 5) + 1) == [LOITER]
    finally:
        obs.close()

    # The paper mission with a 60 s rest at its last waypoint (param1).
    items = load_plan("paper_corridor.plan")
    waypoints = [it[0] for it in items[1:] if it[2] == L.MAV_CMD_NAV_WAYPOINT]
    rest = waypoints[-1]
    seq, frame, cmd, p, x, y, z = items[rest]
    items[rest] = (seq, frame, cmd, [60.0] + p[1:], x, y, z)
    assert upload(m, items)[0] == L.MAV_MISSION_ACCEPTED

    obs = Observer(m)
    try:
        def flown(start, end):
            """From the start request (log index `start`) to the HEARTBEAT
            that shows it disarmed (`end`): AUTO.MISSION, AUTO.LAND, then
            Hold on the ground, every waypoint reached once, in order."""
            assert modes(obs, start, end + 1)[-3:] == [MISSION, LAND, LOITER], modes(obs, start, end + 1)
            assert set(modes(obs, start, end + 1)[:-3]) <= {LOITER}  # armed on the ground
            assert reached(obs, start, end) == waypoints, reached(obs, start, end)
            assert "Mission complete" in texts(obs, start, end)

        def disarmed(after):
            return find(obs, after, "HEARTBEAT",
                        lambda h: is_vehicle_beat(h) and not h.base_mode & L.MAV_MODE_FLAG_SAFETY_ARMED, 120)

        # MAVProxy `mode 4`: DO_SET_MODE base 4 (AUTO_ENABLED) alone.
        assert request(obs, L.MAV_CMD_COMPONENT_ARM_DISARM, 1)[2] == L.MAV_RESULT_ACCEPTED
        i, j, res, said = request(obs, SET_MODE, AUTO)
        assert res == L.MAV_RESULT_ACCEPTED, said
        assert modes(obs, i, j)[-1:] == [MISSION], modes(obs, i, j)  # performed before the ACK
        # Resting at the last waypoint, in the mission: main mode AUTO with
        # no sub mode is the mode it is in (accepted, nothing changes).
        r = find(obs, j, "MISSION_ITEM_REACHED", lambda msg: msg.seq == rest, 120)
        _, k, res, said = request(obs, SET_MODE, CUSTOM, 4, 0)
        assert res == L.MAV_RESULT_ACCEPTED, said
        assert "Mission complete" not in texts(obs, r, k)  # asked within the rest
        end = disarmed(k)
        flown(i, end)

        # The SET_MODE message, base MAV_MODE_AUTO_ARMED (AUTO with other
        # flags): AUTO.MISSION again, from the mission's start.
        assert request(obs, L.MAV_CMD_COMPONENT_ARM_DISARM, 1)[2] == L.MAV_RESULT_ACCEPTED
        i = mark(obs)
        obs.send(lambda mav: mav.set_mode_send(1, L.MAV_MODE_AUTO_ARMED, 0))
        flown(i, disarmed(find(obs, i, "HEARTBEAT", lambda h: is_vehicle_beat(h) and h.custom_mode == MISSION, 10)))
    finally:
        obs.close()
