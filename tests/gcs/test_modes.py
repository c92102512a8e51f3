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
