"""Every mission file shipped in mission/ uploaded and flown by MAVSDK and by
MAVProxy against `morphlink serve` + `morphlink-sitl --lockstep`, each client
through its own API or command line, a pymavlink observer on the same link
naming the modes every phase shows.

Each client reads the files it can: MAVSDK imports a `.plan` itself
(`import_qgroundcontrol_mission`) and gets a `.waypoints` file's rows as
mission items (what an app using MAVSDK does: it has no WPL reader); MAVProxy
`wp load`s a `.waypoints` file and a `.plan` exported to QGC WPL 110 (as QGC
exports it: home first). The infeasible files are refused with a reason the
client shows; the others are flown to their NAV_LAND and disarm.
`bench_500.waypoints` (the 500-item upload benchmark, 565 s of flight) is
uploaded and listed whole, then flown for its first legs and brought home
with RTL: the rest of it repeats the same legs.

The SITL runs in lockstep (as in every test here): simulated time advances
as fast as the service flies it, faster than any `--speed` it could keep up
with, and the clients' own wall-clock timeouts (MAVSDK's 2.5 s mission ACK,
MAVProxy's retries) meet the service's planning time as with a real vehicle."""
import json
import os

import pytest
from mavsdk.plugins.mission_raw import MissionRawError
from pymavlink import mavutil

from conftest import REPO, wait as wait_msg
from test_real_gcs import (MavProxy, Observer, is_subsequence, mavproxy_modes, mavproxy_rate, mavsdk_autopilot,
                           until, upload_and_download)

L = mavutil.mavlink

FLOWN = ["paper_corridor.plan", "paper_corridor.waypoints", "long_corridors.plan",
         "long_corridors.waypoints"]
# File → the text a refusal must show.
REFUSED = {"too_narrow.plan": "corridor 0.08 m <= min arm 0.11 m", "paper_corridor_2s.plan": "tilt",
           "paper_corridor_2s.waypoints": "tilt"}
BENCH = "bench_500.waypoints"
# Legs of the bench mission flown before RTL.
BENCH_LEGS = 3
def test_every_shipped_file_is_covered():
    shipped = {f for f in os.listdir(os.path.join(REPO, "mission")) if f.endswith((".plan", ".waypoints"))}
    assert shipped == set(FLOWN) | set(REFUSED) | {BENCH}, shipped


def path(name):
    return os.path.join(REPO, "mission", name)


def wpl_rows(name):
    """A QGC WPL 110 file's rows: (seq, current, frame, command, p1..p4, x, y, z, autocontinue)."""
    with open(path(name)) as f:
        lines = f.read().split("\n")
    assert lines[0].startswith("QGC WPL 110"), lines[0]
    return [[float(v) for v in l.split("\t")] for l in lines[1:] if l.strip()]


def plan_as_wpl(name, tmp):
    """A .plan exported as QGC does to WPL 110: plannedHomePosition as row 0."""
    with open(path(name)) as f:
        plan = json.load(f)
    lat, lon, alt = plan["mission"]["plannedHomePosition"]
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.3f}\t1"]
    for i, it in enumerate(plan["mission"]["items"], 1):
        assert it["type"] == "SimpleItem", it
        p = ["nan" if v is None else v for v in it["params"]]
        rows.append("\t".join(str(v) for v in [i, 0, it["frame"], it["command"], *p[:7],
                                                int(it.get("autoContinue", True))]))
    out = tmp / (name.rsplit(".", 1)[0] + ".waypoints")
    out.write_text("\n".join(rows) + "\n")
    return out


def mission_commands(name):
    """(command, frame) of the mission items, home excluded."""
    if name.endswith(".plan"):
        with open(path(name)) as f:
            return [(it["command"], it["frame"]) for it in json.load(f)["mission"]["items"]]
    return [(int(r[3]), int(r[2])) for r in wpl_rows(name)[1:]]


def mavsdk_items(name):
    """The mission items a MAVSDK app builds from a .waypoints file (home row left out)."""
    from mavsdk.plugins.mission_raw import MissionItem
    items = []
    for seq, r in enumerate(wpl_rows(name)[1:]):
        frame = int(r[2])
        scale = 1e7 if frame in (L.MAV_FRAME_GLOBAL, L.MAV_FRAME_GLOBAL_RELATIVE_ALT) else 1.0
        items.append(MissionItem(seq, frame, int(r[3]), int(seq == 0), int(r[11]), r[4], r[5], r[6], r[7],
                                 int(round(r[8] * scale)), int(round(r[9] * scale)), r[10],
                                 L.MAV_MISSION_TYPE_MISSION))
    return items


def pymavlink_refusal(m, items):
    """Upload MAVSDK's `items` by pymavlink: the refusal's STATUSTEXT
    chunks (the id of the one starting it) joined in order."""
    m.mav.mission_count_send(1, 1, len(items), L.MAV_MISSION_TYPE_MISSION)
    chunks = []
    while True:
        msg = wait_msg(m, ["MISSION_REQUEST_INT", "MISSION_ACK", "STATUSTEXT"], 120)
        if msg.get_type() == "STATUSTEXT":
            chunks.append(msg)
        elif msg.get_type() == "MISSION_ACK":
            assert msg.type != L.MAV_MISSION_ACCEPTED
            break
        else:
            i = items[msg.seq]
            m.mav.mission_item_int_send(1, 1, i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1,
                                        i.param2, i.param3, i.param4, i.x, i.y, i.z, i.mission_type)
    first = next(c for c in chunks if c.text.startswith("mission refused"))
    mine = [c for c in chunks if c.id == first.id] if first.id else [first]
    assert [c.chunk_seq for c in mine] == list(range(len(mine))), [c.chunk_seq for c in mine]
    return "".join(c.text for c in mine)


@pytest.mark.parametrize("name", FLOWN + list(REFUSED) + [BENCH])
def test_mavsdk_uploads_and_flies(vehicle, name):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.telemetry import Telemetry

    obs = Observer(vehicle.m)
    mav, system = mavsdk_autopilot(vehicle.addrs["gcs"])
    try:
        tel, act, mr = Telemetry(system), Action(system), MissionRaw(system)
        modes = []
        tel.subscribe_flight_mode(lambda m, _ud: (not modes or modes[-1] != m) and modes.append(m))
        texts = []  # what MAVSDK shows the user (a refusal's reason goes to the uploader)
        tel.subscribe_status_text(lambda t, _ud: texts.append(t.text))
        until("health_all_ok", tel.health_all_ok, 20)
        if name.endswith(".plan"):
            items = mr.import_qgroundcontrol_mission(path(name)).mission_items
        else:
            items = mavsdk_items(name)
        assert [(i.command, i.frame) for i in items] == mission_commands(name)

        if name in REFUSED:
            with pytest.raises(MissionRawError) as refused:
                mr.upload_mission(items)
            until(f"the reason ({refused.value}, texts {texts}, observer {obs.texts})",
                  lambda: any("mission refused" in t and REFUSED[name] in t for t in texts), 10)
            print(f"\n{name}: MAVSDK upload_mission raised {refused.value.result}; texts {texts}")
            assert mr.download_mission() == []  # nothing held before, nothing half-taken
            # The whole refusal, in plain ASCII: what MAVSDK joined is what
            # pymavlink receives for the same items, chunk by chunk.
            shown = next(t for t in texts if "mission refused" in t)
            obs.close()
            sent = pymavlink_refusal(vehicle.m, items)
            assert shown == sent and sent.isascii(), (shown, sent)
            return
        # Every file, long_corridors too: the ACK comes with the first
        # timing, well inside MAVSDK's 2.5 s wait (the improved one follows).
        upload_and_download(mr, items)

        act.arm()
        until("armed", tel.armed, 5)
        mr.start_mission()  # from the ground: the mission's take-off first
        obs.wait("mission mode", lambda: obs.mode() == "MISSION", 10)
        if name == BENCH:
            obs.wait(f"{BENCH_LEGS} waypoints", lambda: len(obs.reached) >= BENCH_LEGS, 120)
            act.return_to_launch()
            obs.wait("return to launch", lambda: obs.mode() == "RTL", 10)
        else:
            obs.wait("mission complete", lambda: any("Mission complete" in t for t in obs.texts), 300)
        obs.wait("landing", lambda: obs.mode() == "LAND", 60)
        until("landed and disarmed", lambda: not tel.armed(), 120)
        obs.wait("hold on the ground", lambda: obs.mode() == "LOITER", 10)
        # MAVSDK's own callback may come a heartbeat after the observer's.
        until("MAVSDK shows HOLD", lambda: modes and modes[-1].name == "HOLD", 10)

        seen = [m.name for m in modes]
        print(f"\n{name}: MAVSDK flight modes:", " -> ".join(seen))
        print(f"{name}: pymavlink mode names:", " -> ".join(obs.modes))
        print(f"{name}: MISSION_ITEM_REACHED:", obs.reached)
        middle = ["RETURN_TO_LAUNCH"] if name == BENCH else []
        assert is_subsequence(["HOLD", "MISSION", *middle, "LAND", "HOLD"], seen), seen
        assert is_subsequence(["LOITER", "MISSION", *(["RTL"] if middle else []), "LAND", "LOITER"],
                              obs.modes), obs.modes
        if name != BENCH:
            waypoints = [i.seq for i in items if i.command == L.MAV_CMD_NAV_WAYPOINT]
            assert set(waypoints) <= set(obs.reached), (waypoints, obs.reached)
        assert not [t for t in obs.texts if "Failsafe" in t], obs.texts
        assert {a for a, _, _ in obs.heartbeats} == {L.MAV_AUTOPILOT_PX4}
    finally:
        mav.destroy()
        obs.close()


# MAVProxy 1.8.75's `mode NAME` cannot send a PX4 mode (it passes pymavlink's
# px4_map tuple as one float), so the DO_SET_MODE it would send goes by `long`.
PX4_SUB = {"LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


@pytest.mark.parametrize("name", FLOWN + list(REFUSED) + [BENCH])
def test_mavproxy_loads_and_flies(vehicle, tmp_path, name):
    mavproxy_rate(vehicle.m)
    obs = Observer(vehicle.m)
    wp = path(name) if name.endswith(".waypoints") else plan_as_wpl(name, tmp_path)
    want = [(16, 0)] + mission_commands(name)
    mp = MavProxy(vehicle.addrs["gcs"], tmp_path)
    base = L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavutil.auto_mode_flags
    set_mode = lambda mode: mp.send(f"long MAV_CMD_DO_SET_MODE {base} 4 {PX4_SUB[mode]}")
    try:
        mp.expect("online system 1", 20)
        mp.expect("Mode LOITER", 10)
        mp.send(f"wp load {wp}")
        ack = mp.expect("MISSION_ACK: TYPE_MISSION:", 120)
        if name in REFUSED:
            assert "ACCEPTED" not in ack, ack
            reason = mp.said(lambda l: "mission refused" in l and REFUSED[name] in l, 10, REFUSED[name])
            print(f"\n{name}: MAVProxy said {ack!r}, {reason!r}")
            assert reason.isascii(), reason  # "°" would print as two U+FFFD
            return
        assert ack.endswith("ACCEPTED"), ack
        mp.send("wp list")
        mp.expect(f"Requesting {len(want)} waypoints", 10)
        listed = [mp.expect(" cur=", 30).split() for _ in range(len(want))]
        assert [(int(f[0]), int(f[1])) for f in listed] == want, listed[:5]

        mp.send("arm throttle")
        mp.expect_all(["COMPONENT_ARM_DISARM: ACCEPTED", "ARMED"])
        set_mode("MISSION")
        mp.expect("DO_SET_MODE: ACCEPTED", 20)
        obs.wait("mission mode", lambda: obs.mode() == "MISSION", 10)
        if name == BENCH:
            obs.wait(f"{BENCH_LEGS} waypoints", lambda: len(obs.reached) >= BENCH_LEGS, 120)
            set_mode("RTL")
            mp.expect("DO_SET_MODE: ACCEPTED", 20)
            obs.wait("return to launch", lambda: obs.mode() == "RTL", 10)
        else:
            mp.expect("Mission complete", 300)
        obs.wait("landing", lambda: obs.mode() == "LAND", 60)
        mp.expect("DISARMED", 120)
        obs.wait("hold on the ground", lambda: obs.mode() == "LOITER", 10)

        shown = mavproxy_modes(mp.log)
        print(f"\n{name}: MAVProxy showed:", " -> ".join(shown))
        print(f"{name}: pymavlink mode names:", " -> ".join(obs.modes))
        print(f"{name}: MISSION_ITEM_REACHED:", obs.reached)
        middle = ["RTL"] if name == BENCH else []
        assert is_subsequence(["LOITER", "MISSION", *middle, "LAND"], shown), shown
        assert is_subsequence(["LOITER", "MISSION", *middle, "LAND", "LOITER"], obs.modes), obs.modes
        assert not [t for t in obs.texts if "Failsafe" in t], obs.texts
        assert {a for a, _, _ in obs.heartbeats} == {L.MAV_AUTOPILOT_PX4}
    finally:
        mp.close()
        obs.close()
