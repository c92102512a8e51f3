"""A seeded lossy UDP relay between a ground station and `morphlink serve`.

The ground station sends to the relay's port; the relay forwards each
datagram to the service from its own socket and sends the service's replies
back to the last ground-station address it heard. Each direction drops a
datagram with probability `loss`.

Drops are drawn from one seeded stream per direction and message class
(mission protocol vs everything else), so the telemetry, whose
number depends on timing, does not shift which mission messages are lost:
for one seed the mission exchange sees the same losses on every run.
"""
import random
import select
import socket
import threading

# The mission exchange's message ids (common.xml): ITEM, REQUEST,
# SET_CURRENT, REQUEST_LIST, COUNT, CLEAR_ALL, ACK, REQUEST_INT, ITEM_INT
# (not the MISSION_CURRENT / ITEM_REACHED telemetry).
MISSION_IDS = {39, 40, 41, 43, 44, 45, 47, 51, 73}


def message_id(data):
    """The message id of one MAVLink 1 or 2 frame, or None."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5]
    return None


class LossyRelay:
    def __init__(self, upstream, loss, seed):
        self.upstream = upstream
        self.loss = loss
        self.rng = {
            (d, c): random.Random(f"{seed}/{d}/{c}")
            for d in ("up", "down") for c in ("mission", "other")
        }
        # Counts per direction: [forwarded, dropped], mission messages only.
        self.mission_counts = {"up": [0, 0], "down": [0, 0]}
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.client = None
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def address(self):
        return "%s:%d" % self.front.getsockname()

    def _drop(self, direction, data):
        cls = "mission" if message_id(data) in MISSION_IDS else "other"
        drop = self.rng[(direction, cls)].random() < self.loss
        if cls == "mission":
            self.mission_counts[direction][int(drop)] += 1
        return drop

    def _run(self):
        while self.running:
            ready, _, _ = select.select([self.front, self.back], [], [], 0.1)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.front:
                    self.client = addr
                    if not self._drop("up", data):
                        self.back.sendto(data, self.upstream)
                elif self.client is not None and not self._drop("down", data):
                    self.front.sendto(data, self.client)

    def close(self):
        self.running = False
        self.thread.join()
        self.front.close()
        self.back.close()
