"""What the runtime keeps across restarts: the accepted mission, the parameters, signing state.

A rover that reboots mid-field must come back with the mission and the parameters it had, and
a power cut (or SIGKILL) at any instant must never leave a half-written mission that a restart
would then fly. So every file is written whole to a temporary file beside it, flushed with
``fsync``, and renamed over the old one (``os.replace`` is atomic on POSIX), then the directory
is synced so the rename itself survives a power cut. A reader sees the old file or the new
one, never a mix. Files are JSON with a format tag so a file from elsewhere is refused, not
guessed at.

Reading and writing fail differently, on purpose. Saved state that exists but cannot be read
or trusted stops the runtime at start (``StateFileError``): flying a guess is worse than not
flying. Writing that fails (a read-only or full disk, a directory that cannot be created) only
turns persistence off: the rover keeps running and can still be commanded and brought home,
the first failure is kept in ``write_failure`` for the runtime to report once, and later saves
are skipped until a restart, so the files on disk stay the last ones written whole. A failed
write removes its temporary file.

Layout of ``--state-dir``::

    mission.json     {"format": "ppmc-mission/1", "items": [{MissionItem fields}, ...]}
    rally.json       {"format": "ppmc-rally/1", "items": [...]}: the rally points, as missions
    fence.json       {"format": "ppmc-fence/1", "items": [...]}: the uploaded fence, likewise
    params.json      {"format": "ppmc-params/1", "params": {"NAME": value, ...}}
    signing.json     {"format": "ppmc-signing/1", "timestamp": last MAVLink 2 signing timestamp}
    signing.key      the key set by SETUP_SIGNING (mode 0600), when no --signing-key is given
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.mission import MissionItem

MISSION_FORMAT = "ppmc-mission/1"
RALLY_FORMAT = "ppmc-rally/1"
FENCE_FORMAT = "ppmc-fence/1"
PARAMS_FORMAT = "ppmc-params/1"
SIGNING_FORMAT = "ppmc-signing/1"
_ITEM_FIELDS = tuple(f.name for f in dataclasses.fields(MissionItem))


class StateFileError(ValueError):
    """A state file that exists but cannot be trusted; the message names it and says why."""


def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/ppmc`` or ``~/.local/state/ppmc``, the XDG place for such files."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "ppmc"


def atomic_write(path: Path, data: bytes, mode: int = 0o644) -> None:
    """Replace ``path`` with ``data`` so that readers, and a restart after a crash at any
    instant, see either the old content or the new one.

    The temporary file is created with ``mode`` already set (never readable by others if the
    mode says so, not even for a moment) in the same directory, since a rename across file
    systems is not atomic.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        try:
            os.fchmod(fd, mode)  # an old temporary file keeps its mode through O_CREAT
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:  # a full disk, a directory in the way: leave no half-written file
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _read_json(path: Path, fmt: str) -> Any | None:
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, NotADirectoryError):  # no such file, or no such directory
        return None
    except (OSError, UnicodeDecodeError) as error:
        raise StateFileError(f"cannot read {path}: {error}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise StateFileError(f"{path} is not valid JSON ({error}); move it away") from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise StateFileError(f"{path} is not a {fmt} file; move it away")
    return data


def _write_json(path: Path, data: dict[str, Any], mode: int = 0o644) -> None:
    text = json.dumps(data, indent=1, allow_nan=True) + "\n"
    atomic_write(path, text.encode("utf-8"), mode)


@dataclass(frozen=True)
class WriteFailure:
    """The write that turned persistence off: the file (or directory) and the OS's reason."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.reason}"


class StateStore:
    """The files of one state directory (see the module docstring)."""

    WRITE_PROBE = ".ppmc-write-test"
    """Written and removed by ``prepare``: the one check that the directory takes a file.
    ``os.access`` says yes to root whatever the mode, and knows nothing of read-only mounts."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.mission_path = directory / "mission.json"
        self.rally_path = directory / "rally.json"
        self.fence_path = directory / "fence.json"
        self.params_path = directory / "params.json"
        self.signing_path = directory / "signing.json"
        self.key_path = directory / "signing.key"
        self.write_failure: WriteFailure | None = None
        """The first failed write; from then on nothing more is written (module docstring)."""
        self._failure_taken = False

    def prepare(self) -> None:
        """Create the directory (private: it may hold a signing key) and check that it takes a
        file. StateFileError if ``directory`` is something else than a directory (no state can
        be read from it); a directory that cannot be created or written only turns persistence
        off (``write_failure``)."""
        if self.directory.exists() and not self.directory.is_dir():
            raise StateFileError(f"--state-dir {self.directory} is not a directory")
        try:
            self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        except OSError as error:
            self._failed(self.directory, error)
            return
        probe = self.directory / self.WRITE_PROBE
        try:
            atomic_write(probe, b"")
            probe.unlink()
        except OSError as error:
            self._failed(self.directory, error)

    def _failed(self, path: Path, error: OSError) -> None:
        if self.write_failure is None:
            self.write_failure = WriteFailure(path, error.strerror or str(error))

    def take_write_failure(self) -> WriteFailure | None:
        """The write failure, the first time it is asked for after it happened; else None.
        The runtime reports it from here, once."""
        if self.write_failure is None or self._failure_taken:
            return None
        self._failure_taken = True
        return self.write_failure

    def _save(self, path: Path, data: dict[str, Any]) -> bool:
        """Write one state file unless persistence is off; False if it is (or just went) off."""
        if self.write_failure is not None:
            return False
        try:
            _write_json(path, data)
        except OSError as error:
            self._failed(path, error)
            return False
        return True

    # --- mission ---------------------------------------------------------------------------

    def save_mission(self, items: Sequence[MissionItem]) -> bool:
        return self._save_items(self.mission_path, MISSION_FORMAT, items)

    def load_mission(self) -> list[MissionItem] | None:
        """The saved mission, None if there is none; StateFileError if it is damaged."""
        return self._load_items(self.mission_path, MISSION_FORMAT)

    def save_rally(self, items: Sequence[MissionItem]) -> bool:
        return self._save_items(self.rally_path, RALLY_FORMAT, items)

    def load_rally(self) -> list[MissionItem] | None:
        """The saved rally points, None if there are none; StateFileError if damaged."""
        return self._load_items(self.rally_path, RALLY_FORMAT)

    def save_fence(self, items: Sequence[MissionItem]) -> bool:
        return self._save_items(self.fence_path, FENCE_FORMAT, items)

    def load_fence(self) -> list[MissionItem] | None:
        """The saved fence, None if there is none; StateFileError if damaged."""
        return self._load_items(self.fence_path, FENCE_FORMAT)

    def _save_items(self, path: Path, fmt: str, items: Sequence[MissionItem]) -> bool:
        rows = [dataclasses.asdict(item) for item in items]
        return self._save(path, {"format": fmt, "items": rows})

    def _load_items(self, path: Path, fmt: str) -> list[MissionItem] | None:
        data = _read_json(path, fmt)
        if data is None:
            return None
        rows = data.get("items")
        if not isinstance(rows, list):
            raise StateFileError(f"{path}: 'items' must be a list")
        items = []
        for index, row in enumerate(rows):
            if not isinstance(row, dict) or set(row) != set(_ITEM_FIELDS):
                raise StateFileError(f"{path}: item {index} is malformed")
            try:
                items.append(MissionItem(**row))
            except (TypeError, ValueError) as error:
                raise StateFileError(f"{path}: item {index}: {error}") from None
        return items

    # --- parameters ------------------------------------------------------------------------

    def save_params(self, params: dict[str, float]) -> bool:
        return self._save(self.params_path, {"format": PARAMS_FORMAT, "params": dict(params)})

    def load_params(self) -> dict[str, float]:
        data = _read_json(self.params_path, PARAMS_FORMAT)
        if data is None:
            return {}
        params = data.get("params")
        if not isinstance(params, dict) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in params.values()
        ):
            raise StateFileError(f"{self.params_path}: 'params' must map names to numbers")
        return {str(k): float(v) for k, v in params.items()}

    # --- signing ---------------------------------------------------------------------------

    def save_signing_timestamp(self, timestamp: int) -> bool:
        data = {"format": SIGNING_FORMAT, "timestamp": int(timestamp)}
        return self._save(self.signing_path, data)

    def load_signing_timestamp(self) -> int:
        data = _read_json(self.signing_path, SIGNING_FORMAT)
        if data is None:
            return 0
        value = data.get("timestamp")
        if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 2**48:
            raise StateFileError(f"{self.signing_path}: 'timestamp' must be a 48-bit integer")
        return value

    def remove_key(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.key_path.unlink()
