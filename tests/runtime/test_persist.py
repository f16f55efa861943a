"""Persistence: atomic state files, and SIGKILL of the real runtime mid-upload and mid-write."""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from protocols.mission import MissionItem
from runtime.persist import StateFileError, StateStore, atomic_write
from sim_vehicle.stack import REPO, Gcs, start_runtime, stop, to_e7
from sim_vehicle.stack import child_env as _env
from tests.ground_station.helpers import free_udp_port


def items(n: int, lat0: int = 352_900_000) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=3, command=16, x=lat0 + i, y=-1_207_000_000) for i in range(n)]


def test_round_trip_and_damaged_files_are_refused(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "s")
    store.prepare()
    assert store.load_mission() is None and store.load_params() == {}
    store.save_mission(items(3))
    store.save_params({"WP_BOX_M": 0.7})
    assert store.load_mission() == items(3) and store.load_params() == {"WP_BOX_M": 0.7}
    store.mission_path.write_text('{"format": "ppmc-mission/1", "items": [{"seq": 0}]}')
    with pytest.raises(StateFileError, match="item 0 is malformed"):
        store.load_mission()
    store.mission_path.write_text('{"format": "ppmc-mission/1", "ite')
    with pytest.raises(StateFileError, match="not valid JSON"):
        store.load_mission()
    store.params_path.write_text(json.dumps({"format": "other"}))
    with pytest.raises(StateFileError, match="not a ppmc-params/1 file"):
        store.load_params()


def test_atomic_write_sets_the_mode_before_any_byte_is_written(tmp_path: Path) -> None:
    path = tmp_path / "key"
    atomic_write(path, b"secret", 0o600)
    assert path.stat().st_mode & 0o777 == 0o600 and path.read_bytes() == b"secret"


WRITER = """
import sys
from pathlib import Path
from typing import Any
from protocols.mission import MissionItem
from runtime.persist import StateStore
store = StateStore(Path(sys.argv[1]))
a = [MissionItem(seq=i, frame=3, command=16, x=i, y=7) for i in range(2000)]
b = a[:1999]
store.save_mission(b)
print("ready", flush=True)
while True:
    store.save_mission(a)
    store.save_mission(b)
"""


@pytest.mark.slow
def test_sigkill_during_writes_never_leaves_a_partial_mission(tmp_path: Path) -> None:
    """A process rewriting a 2000- and a 1999-item mission in turn, in a tight loop, is
    SIGKILLed at random moments (nearly all its time is spent inside a write); the file is
    always one whole mission. At least 20 kills, more (up to 60) until kills have landed after
    both writes: on a loaded machine one write can outlast the first few kill delays."""
    store = StateStore(tmp_path)
    rng = random.Random(5)
    lengths: list[int] = []
    while len(lengths) < 20 or (set(lengths) != {1999, 2000} and len(lengths) < 60):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True,
            env=_env(), cwd=REPO,
        )  # fmt: skip
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        time.sleep(rng.uniform(0.0, 0.2 + 0.01 * len(lengths)))
        proc.kill()
        proc.wait()
        mission = store.load_mission()
        assert mission is not None and len(mission) in (1999, 2000)
        assert [m.x for m in mission] == list(range(len(mission)))
        lengths.append(len(mission))
    assert set(lengths) == {1999, 2000}  # kills landed during both writes


def upload_until(gcs: Gcs, mission: list[tuple[int, int]], kill_after: int, proc: Any) -> bool:
    """Upload, SIGKILLing the runtime after ``kill_after`` items were sent; True if the ACK
    arrived first."""
    gcs.mav.mission_count_send(1, 1, len(mission), 0)
    sent = 0
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        for msg in gcs.pump():
            if msg.get_type() == "MISSION_REQUEST_INT":
                lat, lon = mission[msg.seq]
                gcs.mav.mission_item_int_send(
                    1, 1, msg.seq, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0, 0
                )
                sent += 1
                if sent >= kill_after:
                    proc.kill()
                    proc.wait()
                    return False
            elif msg.get_type() == "MISSION_ACK":
                assert msg.type == 0
                return True
    raise AssertionError("upload stalled")


@pytest.mark.slow
def test_sigkill_mid_upload_keeps_the_previous_or_the_new_mission_whole(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    state = tmp_path / "state"
    store = StateStore(state)
    rng = random.Random(11)
    accepted: list[tuple[int, int]] | None = None
    sim_port = free_udp_port()
    outcomes = []
    for _ in range(8):
        gcs = Gcs()
        proc = start_runtime(p_controller_onnx, sim_port, gcs.port, "--state-dir", str(state))
        try:
            gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
            if accepted is not None:  # the restart restored the last accepted mission
                assert [(m.x, m.y) for m in store.load_mission() or []] == accepted
            n = rng.randint(3, 8)
            mission = [to_e7(rng.uniform(-8, 8), rng.uniform(-8, 8)) for _ in range(n)]
            # Kill before the last item (mid-upload) or right as it is sent (mid-write).
            kill_after = rng.choice([rng.randint(1, n - 1), n, n + 1])
            acked = upload_until(gcs, mission, kill_after, proc)
            if acked:
                proc.kill()
                proc.wait()
            saved = [(m.x, m.y) for m in store.load_mission() or []]
            if acked:
                assert saved == mission
            else:
                assert saved in (accepted or [], mission)
            outcomes.append("new" if saved == mission else "old")
            accepted = saved
        finally:
            if proc.poll() is None:
                stop(proc)
            gcs.close()
    assert "new" in outcomes and "old" in outcomes, outcomes
