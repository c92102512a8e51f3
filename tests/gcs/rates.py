"""Messages per second by type that a ground station receives from `morphlink
serve` + `morphlink-sitl --lockstep` at the default telemetry rates: one
pymavlink ground station, 10 s windows of wall time, on the ground before
arming (standby), in the mission (mission/bench_500.waypoints, long enough
to outlast the window) and on the ground after it (landed, disarmed).
Prints a Markdown table (docs/serve.md, "Telemetry rates"). Not a test: a
measurement.

    cargo build --release --workspace --bins
    MORPHLINK_BIN_DIR=$PWD/target/release tests/.venv/bin/python tests/gcs/rates.py
"""
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from conftest import Vehicle, wait  # noqa: E402  (sets MAVLINK20 first)
from test_every_mission import wpl_rows, path  # noqa: E402
from test_real_gcs import Observer  # noqa: E402
from test_serve import upload  # noqa: E402
from test_modes import L, CUSTOM, request, find, is_vehicle_beat  # noqa: E402

WINDOW = 10.0


def main():
    v = Vehicle(pathlib.Path(tempfile.mkdtemp()))
    m = v.m
    try:
        wait(m, "SYS_STATUS", 10, lambda s: s.onboard_control_sensors_health & L.MAV_SYS_STATUS_PREARM_CHECK)
        wait(m, "HOME_POSITION", 10)
        items = [(int(r[0]), int(r[2]), int(r[3]), r[4:8], r[8], r[9], r[10]) for r in wpl_rows("bench_500.waypoints")]
        assert upload(m, items)[0] == L.MAV_MISSION_ACCEPTED
        obs = Observer(m)
        try:
            table = {"standby": obs.rates(WINDOW)}
            assert request(obs, L.MAV_CMD_COMPONENT_ARM_DISARM, 1)[2] == L.MAV_RESULT_ACCEPTED
            _, j, res, said = request(obs, L.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 4)
            assert res == L.MAV_RESULT_ACCEPTED, said
            find(obs, j, "MISSION_ITEM_REACHED", timeout=60)
            table["in mission"] = obs.rates(WINDOW)
            assert obs.mode() == "MISSION" and obs.counts.get("MISSION_ITEM_REACHED", 0) > 1
            _, j, res, said = request(obs, L.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 5)
            assert res == L.MAV_RESULT_ACCEPTED, said
            find(obs, j, "HEARTBEAT", lambda h: is_vehicle_beat(h) and not h.base_mode & L.MAV_MODE_FLAG_SAFETY_ARMED,
                 180)
            table["landed"] = obs.rates(WINDOW)
        finally:
            obs.close()
    finally:
        v.stop()
    names = sorted(n for n in set().union(*table.values()) if max(t.get(n, 0) for t in table.values()) >= 0.05)
    cols = list(table)
    print("| message | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for n in names:
        print(f"| {n} | " + " | ".join(f"{table[c].get(n, 0):.1f}" for c in cols) + " |")
    print("| **total** | " + " | ".join(f"**{sum(table[c].values()):.0f}**" for c in cols) + " |")


if __name__ == "__main__":
    main()
