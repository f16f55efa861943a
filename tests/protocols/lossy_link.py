"""An in-memory MAVLink link that drops, duplicates and reorders, between a GCS and a vehicle.

Messages really go through pymavlink packing and parsing, so source ids, MAVLink 2 extension
fields (``mission_type``) and truncated trailing zeros are exercised as on a socket. Time is
simulated: ``run_until_idle`` steps a fake clock and calls both sides' ``poll``.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Iterable
from typing import Any

from protocols.mavlink import mavlink2
from protocols.mission import GroundMissionClient, VehicleMissionServer


class LossyChannel:
    """One direction of the link. Each message is lost with probability ``loss``, otherwise
    delivered after a random delay (which reorders) and, with probability ``duplicate``,
    delivered a second time after another random delay."""

    def __init__(
        self,
        src_system: int,
        src_component: int,
        rng: random.Random,
        loss: float = 0.0,
        duplicate: float = 0.0,
        max_delay_s: float = 0.2,
    ) -> None:
        self._packer = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._parser = mavlink2.MAVLink(None)
        self._rng = rng
        self.loss, self.duplicate, self.max_delay_s = loss, duplicate, max_delay_s
        self._queue: list[tuple[float, int, bytes]] = []
        self._counter = 0
        self.sent = 0
        self.dropped = 0

    def send(self, msgs: Iterable[Any], now: float) -> None:
        for msg in msgs:
            data = bytes(msg.pack(self._packer))
            self.sent += 1
            copies = 2 if self._rng.random() < self.duplicate else 1
            for _ in range(copies):
                if self._rng.random() < self.loss:
                    self.dropped += 1
                    continue
                self._counter += 1
                delay_s = self._rng.uniform(0.0, self.max_delay_s)
                heapq.heappush(self._queue, (now + delay_s, self._counter, data))

    def receive(self, now: float) -> list[Any]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            _, _, data = heapq.heappop(self._queue)
            out.append(self._parser.decode(bytearray(data)))
        return out

    @property
    def in_flight(self) -> int:
        return len(self._queue)


class LossyLink:
    """A GCS (255, 190) and a vehicle (1, 1) joined by two lossy channels."""

    def __init__(
        self, seed: int, loss: float = 0.0, duplicate: float = 0.0, max_delay_s: float = 0.2
    ) -> None:
        rng = random.Random(seed)
        self.to_vehicle = LossyChannel(255, 190, rng, loss, duplicate, max_delay_s)
        self.to_gcs = LossyChannel(1, 1, rng, loss, duplicate, max_delay_s)

    def run_until_idle(
        self,
        client: GroundMissionClient,
        server: VehicleMissionServer,
        first: list[Any],
        now: float,
        step_s: float = 0.05,
        max_s: float = 300.0,
    ) -> float:
        """Send ``first`` (what ``client.start_*`` returned) and run until the client is done
        and nothing is in flight; returns the simulated time then."""
        self.to_vehicle.send(first, now)
        end = now + max_s
        while now < end and (client.busy or self.to_vehicle.in_flight or self.to_gcs.in_flight):
            now += step_s
            for msg in self.to_vehicle.receive(now):
                self.to_gcs.send(server.handle(msg, now), now)
            self.to_gcs.send(server.poll(now), now)
            for msg in self.to_gcs.receive(now):
                self.to_vehicle.send(client.handle(msg, now), now)
            self.to_vehicle.send(client.poll(now), now)
        return now
