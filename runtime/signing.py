"""MAVLink 2 signing on the runtime's ground-station link: policy, key changes, persistence.

With a key, everything sent is signed and everything received must be validly signed with a
timestamp newer than the last one from the same (link, system, component); pymavlink checks
that and hands unsigned, wrongly signed and replayed packets back as BAD_DATA, which are
dropped and counted here. RADIO_STATUS and RADIO are the exceptions (``protocols.mavlink``),
and so is SETUP_SIGNING, which is let through whatever its signature so that the policy below
sees every attempt (and counts and reports the refused ones) instead of losing them among the
other rejected packets; pymavlink's ``get_signed()`` on it is True only when its signature
checked out against the current key.

SETUP_SIGNING policy (decided by ``setup_signing_decision``, a pure function):

* refused unless addressed to this vehicle (no broadcast key changes);
* refused while armed: a key change mid-drive could cut the GCS off from a moving rover;
* with a key set, accepted only when validly signed with that key (``get_signed()``), so only
  someone holding the current key can change or clear it (an all-zero key turns signing off,
  as the MAVLink spec says);
* without a key, refused unless the operator started the runtime with
  ``--accept-signing-setup`` (``accept_setup``). An unsigned SETUP_SIGNING proves nothing about
  its sender: accepting it by default would let one packet from anyone on the link lock the
  operator's unsigned GCS out, or hand the vehicle to whoever chose the key. The option is for
  provisioning, e.g. MAVProxy's ``signing setup PASSPHRASE``: start with it once, set the key,
  restart without it (the key was saved and is used from then on).

Refusals are counted (``SetupRefusals``) and reported to the GCS as a STATUSTEXT: the first at
once, then at most one every ``REPORT_INTERVAL_S`` while they keep coming, each with the count
so far, because a stranger can send a flood and one STATUSTEXT per packet would flood the
operator's link and log in turn. The total is printed at exit.

The key is written to the ``--signing-key`` file when one was given, else to
``STATE_DIR/signing.key``, atomically and mode 0600, before it is put to use (a key that
could not be saved is not taken: the next start would come up without it); it is never printed
or logged. The outgoing timestamp is saved to ``STATE_DIR/signing.json`` every few seconds and at
exit, and the next start continues above it: replay protection then survives a restart even on
a computer whose clock went backwards (no RTC), because pymavlink refuses a new stream more
than a minute behind the local timestamp.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.mavlink import allow_unsigned, mavlink2, signing_timestamp
from runtime.persist import StateStore, atomic_write

SAVE_INTERVAL_S = 5.0
"""How often the signing timestamp is saved; a restart resumes above the saved value plus
the packets of at most this long (timestamps advance by one per packet sent)."""
RESTART_MARGIN = 100_000 * 60
"""Added to the saved timestamp at start (one minute): covers the packets sent after the last
save, so no timestamp is ever reused after a SIGKILL."""
REPORT_INTERVAL_S = 5.0
"""While SETUP_SIGNINGs keep being refused, the GCS hears of one at most this often (wall
clock); the first of a burst is reported at once."""
SETUP_SIGNING_ID = mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING


def allow_unsigned_or_setup(mav: Any, msg_id: int) -> bool:
    """The runtime's ``allow_unsigned_callback``: the radio messages, and SETUP_SIGNING, which
    ``setup_signing_decision`` judges by its ``get_signed()`` (see the module docstring)."""
    return msg_id == SETUP_SIGNING_ID or allow_unsigned(mav, msg_id)


@dataclass(frozen=True)
class SetupDecision:
    """Whether to take a SETUP_SIGNING, the new key (None: disable), and why: the STATUSTEXT
    for an accepted one, the reason (completing "Key setup refused: ") for a refused one."""

    accept: bool
    key: bytes | None
    reason: str


def setup_signing_decision(
    msg: Any, system_id: int, component_id: int, armed: bool, key_set: bool, *, accept_setup: bool
) -> SetupDecision:
    """The policy of the module docstring, for one received SETUP_SIGNING. ``accept_setup``:
    ``--accept-signing-setup``, which lets an unsigned one set the first key."""
    if msg.target_system != system_id or msg.target_component not in (0, component_id):
        return SetupDecision(False, None, "not addressed to us")
    if armed:
        return SetupDecision(False, None, "vehicle armed")
    if key_set:
        if not msg.get_signed():
            return SetupDecision(False, None, "not signed with our key")
    elif not accept_setup:
        return SetupDecision(False, None, "no --accept-signing-setup")
    key = bytes(msg.secret_key)
    if key == bytes(32):
        if not key_set:
            return SetupDecision(False, None, "signing already off")
        return SetupDecision(True, None, "Signing disabled")
    return SetupDecision(True, key, "Signing key set")


class SetupRefusals:
    """Counts refused SETUP_SIGNINGs and picks the ones the GCS is told about: the first of a
    burst at once, then at most one per ``interval_s`` (wall clock) while they keep coming,
    each carrying the count so far. ``refuse`` returns the STATUSTEXT text, or None."""

    def __init__(self, interval_s: float = REPORT_INTERVAL_S) -> None:
        if not (math.isfinite(interval_s) and interval_s > 0):
            raise ValueError(f"report interval must be a positive number of s, got {interval_s!r}")
        self.interval_s = interval_s
        self.count = 0
        self._reported_at_s: float | None = None

    def refuse(self, reason: str, wall_s: float) -> str | None:
        self.count += 1
        if self._reported_at_s is not None and wall_s - self._reported_at_s < self.interval_s:
            return None
        self._reported_at_s = wall_s
        if self.count == 1:
            return f"Key setup refused: {reason}"
        return f"Key setup refused x{self.count}: {reason}"


class LinkSigning:
    """Signing state of the vehicle's pymavlink connections (one key for every ground-station
    link, each link its own MAVLink link id); ``handle_setup`` applies SETUP_SIGNING."""

    def __init__(
        self,
        conn: Any | Sequence[Any],
        store: StateStore,
        key: bytes | None,
        key_file: Path | None,
        accept_setup: bool = False,
    ) -> None:
        self.conns: list[Any] = list(conn) if isinstance(conn, list | tuple) else [conn]
        self.conn = self.conns[0]
        self.store = store
        self.key_file = key_file if key_file is not None else store.key_path
        self.accept_setup = accept_setup
        self.key: bytes | None = None
        self.rejected = 0
        self.refusals = SetupRefusals()
        self._saved_at_s = -SAVE_INTERVAL_S
        self._floor = store.load_signing_timestamp()
        if key is not None:
            self._enable(key, 0)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def _enable(self, key: bytes, initial: int) -> None:
        start = max(signing_timestamp(time.time()), self._floor + RESTART_MARGIN, initial)
        self.key = key
        for link_id, link in enumerate(self.conns):
            link.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=allow_unsigned_or_setup,
                initial_timestamp=start,
                link_id=link_id,
            )

    def count_rejected(self, msg: Any) -> bool:
        """True (and counted) if a BAD_DATA is a packet the signing check refused."""
        reason = getattr(msg, "reason", "")
        if self.enabled and "signature" in str(reason):
            self.rejected += 1
            return True
        return False

    def handle_setup(
        self, msg: Any, system_id: int, component_id: int, armed: bool, wall_s: float
    ) -> tuple[SetupDecision, str | None]:
        """Judge and apply one SETUP_SIGNING; returns the decision and the STATUSTEXT text for
        the GCS (None: a refusal inside a burst already reported). The key file is written
        before the link changes, so an OSError (raised to the caller) leaves both as they were.
        """
        decision = setup_signing_decision(
            msg, system_id, component_id, armed, self.enabled, accept_setup=self.accept_setup
        )
        if not decision.accept:
            return decision, self.refusals.refuse(decision.reason, wall_s)
        if decision.key is None:
            if self.key_file == self.store.key_path:
                self.store.remove_key()
            else:
                atomic_write(self.key_file, (bytes(32).hex() + "\n").encode(), 0o600)
            for link in self.conns:
                link.disable_signing()
            self.key = None
            return decision, decision.reason
        atomic_write(self.key_file, (decision.key.hex() + "\n").encode(), 0o600)
        self._enable(decision.key, int(msg.initial_timestamp))
        return decision, decision.reason

    def tick(self, wall_s: float, force: bool = False) -> None:
        """Save the outgoing timestamp now and then (and at exit, with ``force``)."""
        if not self.enabled or (not force and wall_s - self._saved_at_s < SAVE_INTERVAL_S):
            return
        self._saved_at_s = wall_s
        newest = max(int(link.mav.signing.timestamp) for link in self.conns)
        self.store.save_signing_timestamp(newest)
