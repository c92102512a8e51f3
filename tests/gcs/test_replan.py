"""A mission uploaded mid-flight: planned from the current state, flown
only when accepted; a refused one leaves the flight as it was."""
from pymavlink import mavutil

from conftest import wait
from test_serve import command, download, follow_flight, load_plan, upload

L = mavutil.mavlink

NEW = [
    (0, L.MAV_FRAME_LOCAL_NED, L.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, float("nan")], 0.0, 0.0, -1.0),
    (1, L.MAV_FRAME_LOCAL_NED, L.MAV_CMD_NAV_WAYPOINT, [0, 0, 0, 0], 2.5, 2.0, -2.0),
    (2, L.MAV_FRAME_LOCAL_NED, L.MAV_CMD_NAV_WAYPOINT, [0, 0, 0, 0], 1.0, -0.5, -1.2),
    (3, L.MAV_FRAME_LOCAL_NED, L.MAV_CMD_NAV_LAND, [0, 0, 0, float("nan")], 1.0, -0.5, 0.0),
]


def reached(m, timeout=300):
    return wait(m, "MISSION_ITEM_REACHED", timeout).seq


def test_mid_flight_upload_refused_then_accepted(vehicle):
    m = vehicle.m
    assert upload(m, load_plan("paper_corridor.plan"))[0] == L.MAV_MISSION_ACCEPTED
    assert command(m, L.MAV_CMD_COMPONENT_ARM_DISARM, 1) == L.MAV_RESULT_ACCEPTED
    assert command(m, L.MAV_CMD_MISSION_START) == L.MAV_RESULT_ACCEPTED
    assert reached(m) == 2
    # Refused in flight: the reason is told, the old mission flies on.
    result, texts = upload(m, load_plan("too_narrow.plan"))
    assert result == L.MAV_MISSION_INVALID_PARAM1, texts
    assert any("refused" in t and "item 3" in t for t in texts), texts
    assert reached(m) == 3
    # Accepted in flight: its waypoints are the ones reached from now on.
    result, texts = upload(m, NEW)
    assert result == L.MAV_MISSION_ACCEPTED, texts
    seen, texts = follow_flight(m)
    assert texts[-1] == "Landed: disarmed", texts
    assert any(t.startswith("New mission takes over in") for t in texts), texts
    assert seen == [1, 2], (seen, texts)
    back = download(m)
    assert [(i.seq, i.command) for i in back] == [(s, c) for s, f, c, *_ in NEW]
    # Landed under the new mission's last waypoint (SITL truth).
    import csv
    with open(vehicle.tmp / "truth.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("z") not in (None, "")]
    last = rows[-1]
    assert abs(float(last["x"]) - 1.0) < 0.2 and abs(float(last["y"]) + 0.5) < 0.2, last
    assert abs(float(last["z"])) < 0.05, last
