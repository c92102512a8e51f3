"""Real ground stations fly `morphlink serve` + `morphlink-sitl --lockstep`:
MAVSDK (the native `mavsdk` package, its own C++ core) and MAVProxy, each
through its own API or command line, with a pymavlink observer on the same
link checking what every ground station sees: one PX4 identity, the mode
names, mission progress."""
import json
import math
import os
import queue
import subprocess
import sys
import threading
import time

from pymavlink import mavutil

from conftest import REPO, wait as wait_msg

L = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)  # the SITL's default home
EARTH_RADIUS = 6_371_000.0


def lat_lon(lat0, lon0, north, east):
    """Degrees of the point `north`, `east` metres from lat0, lon0 (flat
    earth: missions span metres)."""
    return (lat0 + math.degrees(north / EARTH_RADIUS),
            lon0 + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat0)))))


def global_plan(tmp):
    """mission/paper_corridor.plan with its local-NED items (frame 1) in
    MAV_FRAME_GLOBAL_RELATIVE_ALT about the SITL's home, written to tmp:
    what a ground station edits and uploads (the shipped file is global
    already once the mission files are converted; then it is copied)."""
    with open(os.path.join(REPO, "mission", "paper_corridor.plan")) as f:
        plan = json.load(f)
    lat0, lon0, _ = plan["mission"]["plannedHomePosition"]
    for it in plan["mission"]["items"]:
        if it["frame"] == L.MAV_FRAME_LOCAL_NED:
            p = it["params"]
            p[4], p[5] = lat_lon(lat0, lon0, p[4], p[5])
            p[6] = -p[6]
            it["frame"] = L.MAV_FRAME_GLOBAL_RELATIVE_ALT
    path = tmp / "paper_corridor_global.plan"
    path.write_text(json.dumps(plan))
    return path, plan


def global_waypoints(tmp):
    """The same mission as QGC WPL 110 (MAVProxy `wp load`), home first."""
    _, plan = global_plan(tmp)
    lat0, lon0, alt0 = plan["mission"]["plannedHomePosition"]
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.8f}\t{lon0:.8f}\t{alt0:.3f}\t1"]
    for i, it in enumerate(plan["mission"]["items"], 1):
        p = [0 if v is None else v for v in it["params"]]
        rows.append("\t".join(str(v) for v in [i, 0, it["frame"], it["command"], *p[:4]])
                    + f"\t{p[4]:.8f}\t{p[5]:.8f}\t{p[6]:.3f}\t1")
    path = tmp / "paper_corridor_global.waypoints"
    path.write_text("\n".join(rows) + "\n")
    return path, len(rows) - 1


class Observer:
    """Reads the pymavlink link in a thread: every HEARTBEAT (with the mode
    name pymavlink gives it), MISSION_ITEM_REACHED, STATUSTEXT, and a count
    per message type for rates; `log` keeps every message in arrival order,
    so a wait on it never drops what a later check looks for. `send` writes
    on the link from the test's thread."""

    def __init__(self, m):
        self.m = m
        self.log = []  # every message, in arrival order
        self.send_lock = threading.Lock()
        self.heartbeats = []  # (autopilot, mode name, armed)
        self.modes = []  # pymavlink names, on change
        self.reached = []
        self.texts = []
        self.counts = {}
        self.cond = threading.Condition()
        self.stop = False
        self.t = threading.Thread(target=self.run, daemon=True)
        self.t.start()

    def run(self):
        beat = 0.0
        while not self.stop:
            # A ground station heartbeats: the vehicle forgets a peer silent
            # for 10 s (LNK_PEER_TMO), and a long flight outlasts that.
            if time.time() - beat >= 1:
                self.send(lambda mav: mav.heartbeat_send(L.MAV_TYPE_GCS, L.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                beat = time.time()
            msg = self.m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            with self.cond:
                self.log.append(msg)
                self.counts[t] = self.counts.get(t, 0) + 1
                if t == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
                    name = mavutil.interpret_px4_mode(msg.base_mode, msg.custom_mode)
                    self.heartbeats.append((msg.autopilot, name, bool(msg.base_mode & L.MAV_MODE_FLAG_SAFETY_ARMED)))
                    if not self.modes or self.modes[-1] != name:
                        self.modes.append(name)
                elif t == "MISSION_ITEM_REACHED":
                    self.reached.append(msg.seq)
                elif t == "STATUSTEXT":
                    self.texts.append(msg.text)
                self.cond.notify_all()

    def wait(self, what, pred, timeout=60):
        deadline = time.time() + timeout
        with self.cond:
            while not pred():
                left = deadline - time.time()
                if left <= 0:
                    raise AssertionError(f"{what} not within {timeout} s; modes {self.modes}, "
                                         f"reached {self.reached}, texts {self.texts[-8:]}")
                self.cond.wait(left)

    def send(self, f):
        """`f(mav)` sends on the link (pymavlink's sender is not thread-safe)."""
        with self.send_lock:
            f(self.m.mav)

    def mode(self):
        with self.cond:
            return self.modes[-1] if self.modes else None

    def rates(self, seconds=3.0):
        """Messages per second by type over the next `seconds` (wall time)."""
        with self.cond:
            before = dict(self.counts)
        t0 = time.time()
        time.sleep(seconds)  # a measurement window, not a wait for an event
        with self.cond:
            after = dict(self.counts)
        dt = time.time() - t0
        return {k: (after[k] - before.get(k, 0)) / dt for k in after}

    def close(self):
        self.stop = True
        self.t.join()


def until(what, pred, timeout=60):
    """Poll a client API (MAVSDK's getters) until pred() holds."""
    deadline = time.time() + timeout
    while not pred():
        if time.time() > deadline:
            raise AssertionError(f"{what} not within {timeout} s")
        time.sleep(0.05)


def mavsdk_autopilot(addr):
    """MAVSDK as a ground station on the service's GCS port `addr`, and the
    autopilot it found there."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mav.add_any_connection("udpout://" + addr)
    system = mav.first_autopilot(10.0)
    if system is None:
        mav.destroy()
        raise AssertionError("MAVSDK found no autopilot within 10 s")
    return mav, system


def upload_and_download(mr, items):
    """MAVSDK mission_raw upload, then download: the same items come back."""
    mr.upload_mission(items)
    key = lambda i: (i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3))
    assert [key(i) for i in mr.download_mission()] == [key(i) for i in items]


def test_mavsdk_connects_trusts_health_uploads_and_flies_every_phase(vehicle, tmp_path):
    from mavsdk.plugins.action import Action, ActionError, ActionResult
    from mavsdk.plugins.mission_raw import MissionRaw, MissionRawError, MissionRawResult
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    obs = Observer(vehicle.m)
    mav, system = mavsdk_autopilot(vehicle.addrs["gcs"])
    try:
        tel, act, mr, par = Telemetry(system), Action(system), MissionRaw(system), Param(system)
        modes = []
        tel.subscribe_flight_mode(lambda m, _ud: (not modes or modes[-1] != m) and modes.append(m))

        # Health: the usual "wait until health_all_ok" loop ends, on the
        # SYS_STATUS bits, GPS and home the vehicle really has.
        until("health_all_ok", tel.health_all_ok, 20)
        h = tel.health()
        assert h.is_armable and h.is_global_position_ok and h.is_home_position_ok
        home = tel.home()
        assert abs(home.latitude_deg - HOME[0]) < 1e-6 and abs(home.absolute_altitude_m - HOME[2]) < 0.01
        assert tel.flight_mode() == FlightMode.HOLD

        # Parameters through MAVSDK's param plugin.
        assert par.get_param_float("TKO_ALT") > 0
        par.set_param_float("TKO_ALT", 1.5)
        assert par.get_param_float("TKO_ALT") == 1.5

        # QGC .plan import, upload, download: the same items come back.
        path, plan = global_plan(tmp_path)
        items = mr.import_qgroundcontrol_mission(str(path)).mission_items
        assert [(i.command, i.frame) for i in items] == [(it["command"], it["frame"])
                                                         for it in plan["mission"]["items"]]
        upload_and_download(mr, items)

        # Arm and disarm on the ground, then arm, take off, hold.
        act.arm()
        until("armed", tel.armed, 5)
        act.disarm()
        until("disarmed", lambda: not tel.armed(), 5)
        act.arm()
        act.takeoff()
        obs.wait("take-off", lambda: "TAKEOFF" in obs.modes)
        until("hovering after take-off", lambda: tel.flight_mode() == FlightMode.HOLD and tel.in_air(), 30)

        # The mission (DO_SET_MODE AUTO.MISSION): performed, progress reported.
        mr.start_mission()
        obs.wait("mission mode", lambda: obs.mode() == "MISSION", 10)
        obs.wait("first waypoint reached", lambda: len(obs.reached) >= 1)
        act.hold()  # AUTO.LOITER in flight
        obs.wait("hold", lambda: obs.mode() == "LOITER", 10)
        # Hold brakes along the reference (it used to stop the reference
        # dead under a vehicle at mission speed: the overshoot tripped the
        # 2 m tracking failsafe and the vehicle landed). A mission start
        # begins its move from rest where the vehicle is, so while it still
        # brakes the start is refused (with a reason), then accepted.
        try:
            mr.start_mission()
            raise AssertionError("mission start at speed was accepted")
        except MissionRawError as e:
            assert e.result in (MissionRawResult.DENIED, MissionRawResult.ERROR), e
        obs.wait("the reason", lambda: any("once stopped in hold" in t for t in obs.texts), 10)
        assert obs.mode() == "LOITER"
        until("stopped in hold", lambda: speed(tel.velocity_ned()) < 0.1, 30)
        reached = len(obs.reached)
        mr.start_mission()  # resumes at the current item
        obs.wait("mission again", lambda: obs.mode() == "MISSION", 10)
        obs.wait("another waypoint", lambda: len(obs.reached) > reached)
        act.return_to_launch()  # AUTO.RTL
        obs.wait("return to launch", lambda: obs.mode() == "RTL", 10)
        act.land()  # MAV_CMD_NAV_LAND
        obs.wait("landing", lambda: obs.mode() == "LAND", 10)
        until("landed and disarmed", lambda: not tel.armed(), 60)
        obs.wait("hold on the ground", lambda: obs.mode() == "LOITER", 10)

        # Land on the ground is refused, and says why.
        try:
            act.land()
            raise AssertionError("land on the ground was accepted")
        except ActionError as e:
            assert e.result == ActionResult.COMMAND_DENIED

        # What MAVSDK showed, phase by phase, and what pymavlink named.
        seen = [m.name for m in modes]
        want = ["HOLD", "TAKEOFF", "HOLD", "MISSION", "HOLD", "MISSION", "RETURN_TO_LAUNCH", "LAND", "HOLD"]
        assert is_subsequence(want, seen), seen
        assert is_subsequence(["LOITER", "TAKEOFF", "LOITER", "MISSION", "LOITER", "MISSION", "RTL", "LAND",
                               "LOITER"], obs.modes), obs.modes
        print("\nMAVSDK flight modes:", " -> ".join(seen))
        print("pymavlink mode names:", " -> ".join(obs.modes))
        print("MISSION_ITEM_REACHED:", obs.reached)
        assert not [t for t in obs.texts if "Failsafe" in t], obs.texts
        # One identity: every heartbeat of system 1 / component 1 is PX4's.
        assert {a for a, _, _ in obs.heartbeats} == {L.MAV_AUTOPILOT_PX4}
    finally:
        mav.destroy()
        obs.close()


def speed(v):
    return math.sqrt(v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2)


def is_subsequence(want, seen):
    it = iter(seen)
    return all(any(s == w for s in it) for w in want)


def test_messages_a_gcs_receives_are_the_vehicles_own(vehicle):
    """On the ground with the SITL running: the telemetry streams, one PX4
    heartbeat per second (the FC's own is not routed), honest SYS_STATUS."""
    obs = Observer(vehicle.m)
    try:
        obs.wait("home and GPS", lambda: obs.counts.get("HOME_POSITION", 0) >= 1
                 and obs.counts.get("GPS_RAW_INT", 0) >= 1, 20)
        rates = obs.rates(3.0)
        print("\nmessages per second:", {k: round(v, 1) for k, v in sorted(rates.items())})
        for t in ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "SYSTEM_TIME",
                  "HOME_POSITION", "GPS_RAW_INT", "VFR_HUD", "ALTITUDE", "ATTITUDE", "LOCAL_POSITION_NED",
                  "GLOBAL_POSITION_INT"]:
            assert rates.get(t, 0) > 0, (t, rates)
        # HEARTBEAT about 1 Hz (one voice), HOME_POSITION at most 1 Hz.
        assert rates["HEARTBEAT"] < 2.5 and rates["HOME_POSITION"] <= 1.7, rates
        # The default rates (TEL_RATE_HZ 10, PX4 "normal"-like; docs/serve.md):
        # about 80 frames/s on the ground, as many as MAVProxy keeps up with.
        assert sum(rates.values()) < 120 and rates["ATTITUDE"] < 13, rates
        assert {a for a, _, _ in obs.heartbeats} == {L.MAV_AUTOPILOT_PX4}
    finally:
        obs.close()
    m = vehicle.m
    s = m.recv_match(type="SYS_STATUS", blocking=True, timeout=5)
    present, health = s.onboard_control_sensors_present, s.onboard_control_sensors_health
    for bit in [L.MAV_SYS_STATUS_SENSOR_3D_GYRO, L.MAV_SYS_STATUS_SENSOR_3D_ACCEL, L.MAV_SYS_STATUS_SENSOR_3D_MAG,
                L.MAV_SYS_STATUS_SENSOR_GPS, L.MAV_SYS_STATUS_PREARM_CHECK]:
        assert present & bit and health & bit, bit
    assert not present & (L.MAV_SYS_STATUS_GEOFENCE | L.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
                          | L.MAV_SYS_STATUS_SENSOR_BATTERY)
    assert (s.voltage_battery, s.current_battery, s.battery_remaining) == (65535, -1, -1)
    g = m.recv_match(type="GPS_RAW_INT", blocking=True, timeout=5)
    assert g.fix_type == 3 and abs(g.lat / 1e7 - HOME[0]) < 1e-5


class MavProxy:
    """mavproxy.py on the service's GCS port, driven through its stdin."""

    def __init__(self, addr, tmp):
        exe = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
        self.p = subprocess.Popen(
            [sys.executable, exe, "--master=udpout:" + addr, "--source-system=255", "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=tmp, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines = queue.Queue()
        self.log = []
        threading.Thread(target=self.read, daemon=True).start()

    def read(self):
        for chunk in self.p.stdout:
            for line in chunk.replace("\r", "\n").split("\n"):
                if line.strip():
                    self.lines.put(line.strip())

    def send(self, cmd):
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def expect(self, text, timeout=60):
        """Read MAVProxy's output until a line containing `text`."""
        return self.expect_line(lambda line: text in line, timeout, repr(text))

    def said(self, pred, timeout=60, what="the line wanted"):
        """A line already read meeting `pred`, else the next one."""
        for line in self.log:
            if pred(line):
                return line
        return self.expect_line(pred, timeout, what)

    def expect_line(self, pred, timeout=60, what="the line wanted"):
        deadline = time.time() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.time()))
            except queue.Empty:
                raise AssertionError(f"MAVProxy never said {what}; last: {self.log[-15:]}")
            self.log.append(line)
            if pred(line):
                return line

    def expect_all(self, texts, timeout=20):
        """Lines containing each of `texts`, in any order (a HEARTBEAT with
        the new mode may come before or after the COMMAND_ACK)."""
        left = list(texts)
        deadline = time.time() + timeout
        while left:
            line = self.expect("", max(0.0, deadline - time.time()))
            left = [t for t in left if t not in line]
            if time.time() > deadline and left:
                raise AssertionError(f"MAVProxy never said {left}; last: {self.log[-15:]}")

    def close(self):
        self.p.kill()
        self.p.wait()


def mavproxy_rate(m, hz=10.0):
    """Fast telemetry pinned at `hz` (TEL_RATE_HZ; 10 is now the default)
    for a MAVProxy test, whatever the default becomes.

    MAVProxy parses every frame in Python; on a loaded 2-core machine it
    fell behind the old default (50 Hz, ~330 frames/s), its 208 KiB receive buffer
    fills (`ss -uam`: r = rb, drops climbing) and the kernel drops
    COMMAND_ACKs the service did send, so the test fails on a missing
    "Got COMMAND_ACK" line. What MAVProxy is tested for here (its
    commands, its mode names) does not depend on the rate."""
    m.mav.param_set_send(1, 1, b"TEL_RATE_HZ", hz, L.MAV_PARAM_TYPE_REAL32)
    wait_msg(m, "PARAM_VALUE", 5, lambda p: p.param_id == "TEL_RATE_HZ" and p.param_value == hz)


def mavproxy_modes(log):
    """The modes MAVProxy showed, in the order it showed them: its prompt
    (the mode name) and its "Mode X" lines, repeats dropped."""
    seen = [l[5:] if l.startswith("Mode ") else l.split(">")[0] for l in log
            if l.startswith("Mode ") or (l.split() and l.split()[0].endswith(">"))]
    return [p for i, p in enumerate(seen) if i == 0 or seen[i - 1] != p]


def test_mavproxy_loads_lists_arms_and_changes_modes(vehicle, tmp_path):
    mavproxy_rate(vehicle.m)
    obs = Observer(vehicle.m)
    wp, n = global_waypoints(tmp_path)
    _, plan = global_plan(tmp_path)
    want = [(16, 0)] + [(it["command"], it["frame"]) for it in plan["mission"]["items"]]
    mp = MavProxy(vehicle.addrs["gcs"], tmp_path)
    try:
        mp.expect("online system 1", 20)
        mp.expect("Mode LOITER", 10)  # MAVProxy names the PX4 mode
        mp.send(f"wp load {wp}")
        mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED", 120)
        mp.send("wp list")
        mp.expect(f"Requesting {n} waypoints", 10)
        # One line per item downloaded: "COMMAND FRAME X Y Z p1=...".
        listed = [mp.expect(" cur=", 30).split() for _ in range(n)]
        assert [(int(f[0]), int(f[1])) for f in listed] == want, listed
        # MAVProxy 1.8.75's `mode NAME` cannot send a PX4 mode (it passes
        # pymavlink's px4_map tuple as one float: "required argument is not
        # a float"), so the same DO_SET_MODE it would send goes by `long`.
        px4 = {"TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
        base = L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavutil.auto_mode_flags
        set_mode = lambda name: mp.send(f"long MAV_CMD_DO_SET_MODE {base} 4 {px4[name]}")
        mp.send("arm throttle")
        mp.expect_all(["COMPONENT_ARM_DISARM: ACCEPTED", "ARMED"])

        def acked_in(name):
            # ACCEPTED, and the mode is in the next HEARTBEAT, as pymavlink
            # (MAVProxy's mode naming) names it.
            mp.expect("DO_SET_MODE: ACCEPTED", 20)
            obs.wait(name, lambda: name in obs.modes[-2:], 20)

        def shows(name, timeout=60):
            obs.wait(name, lambda: obs.mode() == name, timeout)

        def held(name):
            # A mode the vehicle holds until the test moves on: wait until
            # MAVProxy displays it too (its "Mode X" comes up to 2 s after
            # the change), or the next command can overtake the display.
            shows(name)
            mp.expect_line(lambda l: l == f"Mode {name}" or (bool(l.split()) and l.split()[0].endswith(">")
                                                             and l.split(">")[0] == name),
                           20, f"mode {name} on its display")

        # Take off (AUTO.TAKEOFF), then hover: Hold.
        set_mode("TAKEOFF")
        acked_in("TAKEOFF")
        held("LOITER")
        # From the hover: the mission, and hold again while it flies to its
        # start point (the lockstep SITL flies the whole mission in a few
        # seconds, so the hold goes out right behind the mission).
        set_mode("MISSION")
        set_mode("LOITER")
        acked_in("MISSION")
        acked_in("LOITER")
        set_mode("RTL")
        acked_in("RTL")
        shows("LAND")
        mp.expect("DISARMED", 60)
        held("LOITER")
        # The whole mission from the ground, by MAVProxy's own `mode 4`
        # (DO_SET_MODE base 4, AUTO_ENABLED alone: AUTO.MISSION to PX4's
        # commander), then its NAV_LAND.
        mp.send("arm throttle")
        mp.expect_all(["COMPONENT_ARM_DISARM: ACCEPTED", "ARMED"])
        mp.send("mode 4")
        acked_in("MISSION")
        mp.expect("Mission complete", 120)
        shows("LAND")
        mp.expect("DISARMED", 60)
        held("LOITER")
        # LAND on the ground: refused, with the reason.
        set_mode("LAND")
        mp.expect_all(["DO_SET_MODE: DENIED", "Mode change refused: not in flight"])
        # MAVProxy's own display: its prompt is the mode name (it also says
        # "Mode X", at most every 2 s).
        shown = mavproxy_modes(mp.log)
        print("\nMAVProxy showed:", " -> ".join(shown))
        assert is_subsequence(["LOITER", "TAKEOFF", "LOITER", "MISSION", "LAND", "LOITER", "MISSION", "LAND"],
                              shown), shown
        print("pymavlink mode names:", " -> ".join(obs.modes))
        assert is_subsequence(["LOITER", "TAKEOFF", "LOITER", "MISSION", "LOITER", "RTL", "LAND", "LOITER",
                               "MISSION", "LAND", "LOITER"], obs.modes), obs.modes
        assert len(obs.reached) >= 5, obs.reached
        assert {a for a, _, _ in obs.heartbeats} == {L.MAV_AUTOPILOT_PX4}
    finally:
        mp.close()
        obs.close()


def test_mavproxy_flies_by_the_commands_that_stand_in_for_mode_names(vehicle, tmp_path):
    """MAVProxy 1.8.75's `mode NAME` cannot command a PX4 vehicle, whatever
    the vehicle advertises (docs/serve.md): the error a user sees, then the
    `long` commands docs/serve.md gives instead, each ACCEPTED and performed."""
    mavproxy_rate(vehicle.m)
    obs = Observer(vehicle.m)
    wp, _ = global_waypoints(tmp_path)
    mp = MavProxy(vehicle.addrs["gcs"], tmp_path)

    def command(cmd, *then):
        """`long cmd`: ACCEPTED, then the modes `then` in order (from the
        HEARTBEATs since it was sent)."""
        k = len(obs.modes)
        mp.send(f"long MAV_CMD_{cmd}")
        mp.expect(f"{cmd.split()[0]}: ACCEPTED", 20)
        obs.wait(f"{then} after {cmd}", lambda: is_subsequence(then, obs.modes[k:]), 60)

    try:
        mp.expect("online system 1", 20)
        mp.expect("Mode LOITER", 10)
        mp.send("mode RTL")
        mp.expect("required argument is not a float", 10)
        mp.send(f"wp load {wp}")
        mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED", 120)
        mp.send("arm throttle")
        mp.expect_all(["COMPONENT_ARM_DISARM: ACCEPTED", "ARMED"])
        # MISSION from the ground, then LAND where it is.
        command("MISSION_START", "MISSION")
        obs.wait("the first waypoint", lambda: len(obs.reached) >= 1, 60)
        command("NAV_LAND", "LAND", "LOITER")
        mp.expect("DISARMED", 60)
        # Take off, hold, then RTL home and its landing.
        mp.send("arm throttle")
        mp.expect_all(["COMPONENT_ARM_DISARM: ACCEPTED", "ARMED"])
        command("NAV_TAKEOFF 0 0 0 0 0 0 2", "TAKEOFF", "LOITER")
        command("NAV_RETURN_TO_LAUNCH", "RTL", "LAND", "LOITER")
        mp.expect("DISARMED", 60)
        assert not [t for t in obs.texts if "Failsafe" in t], obs.texts
    finally:
        mp.close()
        obs.close()
