"""Write the seed corpora (fuzz/corpus/*/seed-*): a few valid MAVLink 2
frames and message sequences, the shipped mission files, a parameter file.
Run from fuzz/: python3 make_seeds.py"""
import shutil
import struct

EXTRA = {0: 50, 23: 168, 44: 221, 73: 38, 76: 152, 51: 196, 43: 132, 47: 153, 45: 232, 256: 71}


def crc(data, extra):
    c = 0xFFFF
    for b in list(data) + [extra]:
        t = b ^ (c & 0xFF)
        t = (t ^ (t << 4)) & 0xFF
        c = ((c >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return c


def frame(msgid, payload, seq=0, sys=255, comp=190):
    while len(payload) > 1 and payload[-1] == 0:
        payload = payload[:-1]
    hdr = bytes([len(payload), 0, 0, seq, sys, comp]) + struct.pack("<I", msgid)[:3]
    body = hdr + payload
    return b"\xfd" + body + struct.pack("<H", crc(body, EXTRA[msgid]))


hb = frame(0, struct.pack("<IBBBBB", 0, 6, 8, 0, 4, 3))
arm = frame(76, struct.pack("<7fHBBB", 1, 0, 0, 0, 0, 0, 0, 400, 1, 1, 0), 1)
arm_c2 = frame(76, struct.pack("<7fHBBB", 0, 21196, 0, 0, 0, 0, 0, 400, 1, 2, 0), 2)
count = frame(44, struct.pack("<HBBBI", 3, 1, 1, 0, 0), 3)
item = frame(73, struct.pack("<4fiifHHBBBBBB", 0, 0, 0, float("nan"), 0, 0, -1.0, 0, 22, 1, 1, 1, 1, 1, 0), 4)
pset = frame(23, struct.pack("<fBB16sB", 2.0, 1, 1, b"FS_GCS_ACT", 9), 5)
unknown = b"\xfd\x03\x00\x00\x06\xff\xbe\x60\xea\x00\x01\x02\x03\x00\x00"
for name, data in {
    "seed-heartbeat": hb,
    "seed-arm": arm,
    "seed-force-disarm-comp2": arm_c2,
    "seed-upload": count + item + item,
    "seed-param-set": pset,
    "seed-mixed": hb + b"junk" + arm + unknown + pset,
}.items():
    open(f"corpus/frame_dispatch/{name}", "wb").write(data)


def step(sel, dt, who, payload):
    return bytes([sel, dt, who, len(payload)]) + payload


count_p = struct.pack("<HBBBI", 2, 1, 1, 0, 0)
item_p = lambda seq, cmd: struct.pack("<4fiifHHBBBBBB", 0, 0, 0, 0, 0, 0, -1.0, seq, cmd, 1, 1, 1, 1, 1, 0)
open("corpus/mission_protocol/seed-upload", "wb").write(
    step(6, 1, 0, count_p) + step(10, 1, 0, item_p(0, 22)) + step(10, 1, 0, item_p(1, 16)))
open("corpus/mission_protocol/seed-two-senders", "wb").write(
    step(6, 1, 0, count_p) + step(6, 1, 3, count_p) + step(10, 200, 0, item_p(0, 22))
    + step(5, 1, 1, struct.pack("<BBB", 1, 1, 0)) + step(7, 1, 0, struct.pack("<BBB", 1, 1, 0)))
for f in ["paper_corridor.plan", "paper_corridor.waypoints", "too_narrow.plan", "long_corridors.waypoints"]:
    shutil.copy(f"../mission/{f}", f"corpus/mission_files/seed-{f}")
toml = b'TKO_ALT = 2.0\nMPC_NY = 30\nGCS_SYSID_1 = 255\n'
open("corpus/params/seed-file-and-sets", "wb").write(
    bytes([len(toml)]) + toml + bytes([0, 0, 3]) + struct.pack("<f", 1.5) + bytes([0x40, 1]) + b"NOPE" + b"\0" * 12 + struct.pack("<f", 1.0))
