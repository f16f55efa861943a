"""How many replies each ground-station sender may cause: one token bucket per sender.

Every request a sender makes (PARAM_REQUEST_LIST, MISSION_REQUEST_LIST, COMMAND_LONG, ...) makes
the vehicle send replies on the same link as everyone's telemetry. A sender that floods the
vehicle with valid requests would otherwise fill that link with replies, and the operator's
telemetry and answers would queue behind them. So each sender, named by its (system id,
component id), has a bucket of ``burst`` replies that refills at ``replies_per_s``. A request
is handled only while its sender's bucket is not empty, and all the replies it causes are then
sent (a parameter list is never cut short) and taken from the bucket, which may go below zero
and must refill before that sender is heard again. A sender refused is not answered: MAVLink's
request-reply protocols retry, so a well-behaved ground station only slows down.

Sans-IO: ``now`` is injected, as everywhere in the vehicle's logic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Sender = tuple[int, int]
"""(system id, component id) of a message's source."""


@dataclass(frozen=True)
class ReplyBudgetSettings:
    """The buckets' size and refill rate. The defaults leave room for what a ground station
    asks on connect (all 10 parameters, the mission, the home position and a few commands)
    and cap a flooding sender at about a tenth of what the link carries for everyone."""

    replies_per_s: float = 50.0
    burst: float = 100.0
    max_senders: int = 64
    """Buckets kept; the least recently heard sender's is dropped beyond it, so spoofed sender
    ids cannot grow memory without bound."""

    def __post_init__(self) -> None:
        for name in ("replies_per_s", "burst"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.max_senders < 1:
            raise ValueError(f"max_senders must be >= 1, got {self.max_senders}")


@dataclass
class _Bucket:
    tokens: float
    refilled_s: float


class ReplyBudget:
    """``allow(sender, now)`` before handling a request; ``spend(sender, replies)`` after."""

    def __init__(self, settings: ReplyBudgetSettings | None = None) -> None:
        self.settings = settings or ReplyBudgetSettings()
        self._buckets: dict[Sender, _Bucket] = {}
        self.refused = 0
        """Requests not handled because their sender's bucket was empty."""

    def allow(self, sender: Sender, now: float) -> bool:
        s = self.settings
        bucket = self._buckets.pop(sender, None)  # re-inserted last: most recently heard
        if bucket is None:
            bucket = _Bucket(s.burst, now)
            if len(self._buckets) >= s.max_senders:
                del self._buckets[next(iter(self._buckets))]
        elapsed_s = max(0.0, now - bucket.refilled_s)
        bucket.tokens = min(s.burst, bucket.tokens + elapsed_s * s.replies_per_s)
        bucket.refilled_s = now
        self._buckets[sender] = bucket
        if bucket.tokens > 0:
            return True
        self.refused += 1
        return False

    def spend(self, sender: Sender, replies: int) -> None:
        bucket = self._buckets.get(sender)
        if bucket is not None:
            bucket.tokens -= replies
