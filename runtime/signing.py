"""MAVLink 2 signing on the runtime's ground-station link: policy, key changes, persistence.

With a key, everything sent is signed and everything received must be validly signed with a
timestamp newer than the last one from the same (link, system, component); pymavlink checks
that and hands unsigned, wrongly signed and replayed packets back as BAD_DATA, which are
dropped and counted here. RADIO_STATUS and RADIO are the exceptions (``protocols.mavlink``).

SETUP_SIGNING policy (decided by ``setup_signing_decision``, a pure function):

* refused while armed: a key change mid-drive could cut the GCS off from a moving rover;
* refused unless addressed to this vehicle (no broadcast key changes);
* with a key set, only a validly signed SETUP_SIGNING reaches this code at all (pymavlink
  rejects the rest), so only someone holding the current key can change or clear it
  (an all-zero key turns signing off, as the MAVLink spec says);
* without a key, an unsigned SETUP_SIGNING is accepted (trust on first use): such a link is
  unauthenticated anyway, and anyone on it could arm the rover; this is what lets MAVProxy's
  ``signing setup PASSPHRASE`` enable signing. Start with ``--signing-key`` to close that door.

The key is written to the ``--signing-key`` file when one was given, else to
``STATE_DIR/signing.key``, atomically and mode 0600; it is never printed or logged. The
outgoing timestamp is saved to ``STATE_DIR/signing.json`` every few seconds and at exit, and
the next start continues above it: replay protection then survives a restart even on a
computer whose clock went backwards (no RTC), because pymavlink refuses a new stream more
than a minute behind the local timestamp.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.mavlink import allow_unsigned, signing_timestamp
from runtime.persist import StateStore, atomic_write

SAVE_INTERVAL_S = 5.0
"""How often the signing timestamp is saved; a restart resumes above the saved value plus
the packets of at most this long (timestamps advance by one per packet sent)."""
RESTART_MARGIN = 100_000 * 60
"""Added to the saved timestamp at start (one minute): covers the packets sent after the last
save, so no timestamp is ever reused after a SIGKILL."""


@dataclass(frozen=True)
class SetupDecision:
    """Whether to take a SETUP_SIGNING, the new key (None: disable), and what to tell the GCS."""

    accept: bool
    key: bytes | None
    reason: str


def setup_signing_decision(
    msg: Any, system_id: int, component_id: int, armed: bool, key_set: bool
) -> SetupDecision:
    """The policy of the module docstring, for one received SETUP_SIGNING."""
    if msg.target_system != system_id or msg.target_component not in (0, component_id):
        return SetupDecision(False, None, "Signing: SETUP_SIGNING not addressed to us")
    if armed:
        return SetupDecision(False, None, "Signing: key change refused while armed")
    if key_set and not msg.get_signed():
        return SetupDecision(False, None, "Signing: unsigned SETUP_SIGNING refused")
    key = bytes(msg.secret_key)
    if key == bytes(32):
        if not key_set:
            return SetupDecision(False, None, "Signing: already off")
        return SetupDecision(True, None, "Signing disabled")
    return SetupDecision(True, key, "Signing key set")


class LinkSigning:
    """Signing state of one pymavlink connection; ``handle_setup`` applies SETUP_SIGNING."""

    def __init__(
        self, conn: Any, store: StateStore, key: bytes | None, key_file: Path | None
    ) -> None:
        self.conn = conn
        self.store = store
        self.key_file = key_file if key_file is not None else store.key_path
        self.key: bytes | None = None
        self.rejected = 0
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
        self.conn.setup_signing(
            key,
            sign_outgoing=True,
            allow_unsigned_callback=allow_unsigned,
            initial_timestamp=start,
            link_id=0,
        )

    def count_rejected(self, msg: Any) -> bool:
        """True (and counted) if a BAD_DATA is a packet the signing check refused."""
        reason = getattr(msg, "reason", "")
        if self.enabled and "signature" in str(reason):
            self.rejected += 1
            return True
        return False

    def handle_setup(
        self, msg: Any, system_id: int, component_id: int, armed: bool
    ) -> SetupDecision:
        decision = setup_signing_decision(msg, system_id, component_id, armed, self.enabled)
        if not decision.accept:
            return decision
        if decision.key is None:
            self.conn.disable_signing()
            self.key = None
            if self.key_file == self.store.key_path:
                self.store.remove_key()
            else:
                atomic_write(self.key_file, (bytes(32).hex() + "\n").encode(), 0o600)
            return decision
        atomic_write(self.key_file, (decision.key.hex() + "\n").encode(), 0o600)
        self._enable(decision.key, int(msg.initial_timestamp))
        return decision

    def tick(self, wall_s: float, force: bool = False) -> None:
        """Save the outgoing timestamp now and then (and at exit, with ``force``)."""
        if not self.enabled or (not force and wall_s - self._saved_at_s < SAVE_INTERVAL_S):
            return
        self._saved_at_s = wall_s
        self.store.save_signing_timestamp(int(self.conn.mav.signing.timestamp))
