"""A 100-leg mission, corridors on a fifth of its legs, uploaded through
MAVSDK-Python (`mission_raw.upload_mission`) to `morphlink serve` +
`morphlink-sitl --lockstep` with no leg durations (automatic timing, #13),
then downloaded, started and brought home.

The mission is the planner bench's 100-leg row (`benches/planner.rs`,
`automatic_timing_corridors_on_a_fifth/100`): the same zig-zag, in
MAV_FRAME_GLOBAL_RELATIVE_ALT about the SITL's default home, as a ground
station sends it.

MAVSDK waits 2.5 s for the final MISSION_ACK after its last item (5 × its
0.5 s timeout; it re-sends nothing meanwhile: docs/serve.md). The service
answers with the first timing that keeps every limit (a few QP solves:
~0.3 s for these 100 legs) and improves it afterwards (~5 s quiet), so the upload
passes on any machine; the mission, started during the improvement, waits
at its start point for it and flies the improved plan."""
import math
import re
import time

from mavsdk.plugins.mission_raw import MissionItem, MissionRawError
from pymavlink import mavutil

from test_real_gcs import HOME, Observer, lat_lon, mavsdk_autopilot, until

L = mavutil.mavlink
LEGS = 100
CORRIDOR = 31010  # morphlink's MAV_CMD: corridor on the next leg
SUMMARY = r"legs (\d+), ([\d.]+) s, min arm ([\d.]+) m, planned in (\d+) ms"


def zigzag(legs):
    """MAVSDK mission items: take-off to 3 m at home, `legs` waypoints of
    the bench's zig-zag (a 0.25 m corridor before every fifth, from the
    third), no leg durations, then a landing at the last waypoint."""
    lat0, lon0, _ = HOME
    out = []

    def add(frame, command, params=(0, 0, 0, 0), ned=None):
        if ned is None:
            x = y = 0
            z = 0.0
        else:
            lat, lon = lat_lon(lat0, lon0, ned[0], ned[1])
            x, y, z = round(lat * 1e7), round(lon * 1e7), -ned[2]
        out.append(MissionItem(len(out), frame, command, int(not out), 1, *map(float, params), x, y, z,
                               L.MAV_MISSION_TYPE_MISSION))

    add(L.MAV_FRAME_GLOBAL_RELATIVE_ALT, L.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan), (0.0, 0.0, -3.0))
    for k in range(legs):
        if k % 5 == 2:
            add(L.MAV_FRAME_MISSION, CORRIDOR, (0.25, 0.3, 0, 0))
        to = (3.0 * math.cos(k) + 0.5 * k, 2.5 * math.sin(1.3 * k), -3.0 - math.sin(0.7 * k))
        add(L.MAV_FRAME_GLOBAL_RELATIVE_ALT, L.MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), to)
    add(L.MAV_FRAME_GLOBAL_RELATIVE_ALT, L.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan), (*to[:2], 0.0))
    return out


def key(i):
    return (i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3))


def test_mavsdk_uploads_100_auto_timed_legs_and_the_vehicle_starts_them(vehicle):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.telemetry import Telemetry

    items = zigzag(LEGS)
    waypoints = [i.seq for i in items if i.command == L.MAV_CMD_NAV_WAYPOINT]
    assert len(waypoints) == LEGS and len(items) > LEGS
    obs = Observer(vehicle.m)
    mav, system = mavsdk_autopilot(vehicle.addrs["gcs"])
    try:
        tel, act, mr = Telemetry(system), Action(system), MissionRaw(system)
        texts = []  # as MAVSDK shows them (chunks joined)
        tel.subscribe_status_text(lambda t, _ud: texts.append(t.text))
        until("health_all_ok", tel.health_all_ok, 20)

        # The upload: MAVSDK raises MissionRawError (TIMEOUT) if the final
        # ACK does not come within its wait.
        t0 = time.time()
        try:
            mr.upload_mission(items)
        except MissionRawError as e:
            raise AssertionError(f"upload_mission of {len(items)} items: {e.result.name} after "
                                 f"{time.time() - t0:.1f} s") from None
        print(f"\nupload_mission of {len(items)} items: {time.time() - t0:.2f} s to the ACK")
        assert [key(i) for i in mr.download_mission()] == [key(i) for i in items]
        # The plan summary every ground station gets: the first timing's,
        # then the improved one's.
        text = lambda start: next((t for t in texts if t.startswith(start)), None)
        until(f"the plan summary (texts {texts})", lambda: text("legs ") is not None, 10)
        first = text("legs ")
        print(f"plan summary: {first!r}")
        m = re.match(SUMMARY, first)
        assert m and first.endswith("; improving its timing"), first
        legs, first_s, min_arm = int(m[1]), float(m[2]), float(m[3])
        assert legs == LEGS, first
        # The corridors need the arm shorter than the 0.25 m half width.
        assert min_arm < 0.25, first

        # Started from the ground during the improvement: its take-off,
        # a wait at the start point until the improved plan is in, the
        # first waypoint, then home.
        act.arm()
        until("armed", tel.armed, 5)
        mr.start_mission()
        obs.wait("mission mode", lambda: obs.mode() == "MISSION", 20)
        improved = lambda: text("Timing improved: ")
        until(f"the improved timing (texts {texts})", lambda: improved() is not None, 300)
        print(f"improved: {improved()!r}")
        m = re.match(SUMMARY, improved().removeprefix("Timing improved: "))
        assert m and int(m[1]) == LEGS, improved()
        # The bench's 100 legs fly about 110.8 s improved, 155.5 s first.
        assert float(m[2]) < 0.8 * first_s, (first, improved())
        obs.wait("the first waypoint", lambda: waypoints[0] in obs.reached, 60)
        # The legs began only once the improved plan was in.
        at = lambda start: next(i for i, t in enumerate(obs.texts) if t.startswith(start))
        assert at("Timing improved") < at("Mission started"), obs.texts
        act.return_to_launch()
        obs.wait("return to launch", lambda: obs.mode() == "RTL", 10)
        obs.wait("landing", lambda: obs.mode() == "LAND", 60)
        until("landed and disarmed", lambda: not tel.armed(), 60)
        assert obs.reached[0] == waypoints[0], obs.reached
        assert not [t for t in obs.texts if "Failsafe" in t], obs.texts
    finally:
        mav.destroy()
        obs.close()
