"""A UDP proxy that drops, duplicates and reorders datagrams, for tests between real processes.

::

    client (e.g. ppmc-runtime --gcs udpout:127.0.0.1:PROXY)  <->  proxy  <->  upstream (ppmc-gcs)

The proxy listens on ``port``; the first address that sends to it becomes the client, and its
datagrams go to ``upstream`` from a second socket, whose replies go back to the client. Each
datagram, each way, is dropped with probability ``drop``; otherwise it is held for a random
delay of up to ``max_delay_s`` (so later datagrams can overtake it: reordering, with
probability ``reorder``; the others go out at once) and sent a second time with probability
``duplicate``. One ``random.Random(seed)`` drives every choice. The probabilities are plain
attributes and may be changed while it runs (e.g. a clean link for a final check).
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field


@dataclass
class ProxyStats:
    forwarded: int = 0
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0
    by_direction: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})


class LossyUdpProxy:
    """See the module docstring. Use as a context manager; ``port`` is where to send."""

    def __init__(
        self,
        upstream: tuple[str, int],
        *,
        drop: float = 0.0,
        duplicate: float = 0.0,
        reorder: float = 0.0,
        max_delay_s: float = 0.05,
        seed: int = 0,
        port: int = 0,
    ) -> None:
        for name, p in (("drop", drop), ("duplicate", duplicate), ("reorder", reorder)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        self.upstream = upstream
        self.drop, self.duplicate, self.reorder, self.max_delay_s = (
            drop, duplicate, reorder, max_delay_s,
        )  # fmt: skip
        self._rng = random.Random(seed)
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", port))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", 0))
        self.port: int = self._front.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.stats = ProxyStats()
        self._queue: list[tuple[float, int, socket.socket, tuple[str, int], bytes]] = []
        self._counter = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-udp-proxy", daemon=True)

    def __enter__(self) -> LossyUdpProxy:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self._front.close()
        self._back.close()

    def _schedule(self, sock: socket.socket, to: tuple[str, int], data: bytes, way: str) -> None:
        rng, now = self._rng, time.monotonic()
        copies = 2 if rng.random() < self.duplicate else 1
        self.stats.duplicated += copies - 1
        for _ in range(copies):
            if rng.random() < self.drop:
                self.stats.dropped += 1
                continue
            delay = rng.uniform(0.0, self.max_delay_s) if rng.random() < self.reorder else 0.0
            self.stats.delayed += delay > 0
            self._counter += 1
            heapq.heappush(self._queue, (now + delay, self._counter, sock, to, data))
            self.stats.by_direction[way] += 1

    def _flush(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, sock, to, data = heapq.heappop(self._queue)
            try:
                sock.sendto(data, to)
                self.stats.forwarded += 1
            except OSError:
                pass  # the peer is not up (yet): as lossy as the rest

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.01
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            ready, _, _ = select.select([self._front, self._back], [], [], timeout)
            for sock in ready:
                try:
                    data, sender = sock.recvfrom(65536)
                except OSError:
                    continue
                if sock is self._front:
                    self.client = sender
                    self._schedule(self._back, self.upstream, data, "up")
                elif self.client is not None:
                    self._schedule(self._front, self.client, data, "down")
            self._flush()
