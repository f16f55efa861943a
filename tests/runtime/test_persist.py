"""Persistence: atomic state files, and SIGKILL of the real runtime mid-upload and mid-write."""

from __future__ import annotations

import errno
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from protocols.mission import MissionItem
from runtime.persist import StateFileError, StateStore, atomic_write
from sim_vehicle.stack import REPO, Gcs, free_udp_port, start_runtime, stop, to_e7
from sim_vehicle.stack import child_env as _env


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


def test_rally_points_persist_apart_from_the_mission(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "s")
    store.prepare()
    assert store.load_rally() is None
    rally = [MissionItem(seq=0, frame=3, command=5100, x=352_900_000, y=-1_207_000_000,
                         mission_type=2)]  # fmt: skip
    store.save_mission(items(2))
    store.save_rally(rally)
    assert store.load_rally() == rally and store.load_mission() == items(2)
    store.rally_path.write_text(json.dumps({"format": "ppmc-mission/1", "items": []}))
    with pytest.raises(StateFileError, match=r"rally\.json is not a ppmc-rally/1 file"):
        store.load_rally()
    fence = [MissionItem(seq=0, frame=3, command=5003, param1=5.0, x=352_900_000,
                         y=-1_207_000_000, mission_type=1)]  # fmt: skip
    assert store.load_fence() is None
    store.save_fence(fence)
    assert store.load_fence() == fence and store.load_mission() == items(2)


def test_atomic_write_sets_the_mode_before_any_byte_is_written(tmp_path: Path) -> None:
    path = tmp_path / "key"
    atomic_write(path, b"secret", 0o600)
    assert path.stat().st_mode & 0o777 == 0o600 and path.read_bytes() == b"secret"


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two failures that happen as root too (root ignores permission bits, so a read-only
    directory proves nothing here): a full disk (os.write raising ENOSPC, as it would) and a
    directory where the file should go (rename(2) onto a directory fails with EISDIR)."""
    path = tmp_path / "mission.json"
    atomic_write(path, b"old")

    def full(fd: int, data: Any) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with monkeypatch.context() as m:
        m.setattr(os, "write", full)
        with pytest.raises(OSError, match="No space left"):
            atomic_write(path, b"new")
    assert path.read_bytes() == b"old" and leftovers(tmp_path) == []
    (tmp_path / "dir").mkdir()
    with pytest.raises(IsADirectoryError):
        atomic_write(tmp_path / "dir", b"new")
    assert leftovers(tmp_path) == []


def test_the_first_failed_write_turns_persistence_off(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "s")
    store.prepare()
    assert store.write_failure is None and store.take_write_failure() is None
    assert store.save_mission(items(2))
    store.mission_path.unlink()
    store.mission_path.mkdir()  # the rename onto it fails, even for root
    assert not store.save_mission(items(3))
    failure = store.take_write_failure()
    assert failure is not None and failure.path == store.mission_path
    assert str(failure) == f"cannot write {store.mission_path}: Is a directory"
    assert store.take_write_failure() is None  # reported once
    assert not store.save_params({"WP_BOX_M": 0.7})  # off: not even tried
    assert not store.params_path.exists() and leftovers(store.directory) == []


def test_prepare_refuses_a_file_but_runs_on_without_a_directory(tmp_path: Path) -> None:
    """A --state-dir that is a file holds no state that could be read: refused. One that
    cannot be created (its parent is a file: ENOTDIR, as root too) holds nothing to read:
    the store works without persistence."""
    a_file = tmp_path / "file"
    a_file.write_text("")
    with pytest.raises(StateFileError, match="is not a directory"):
        StateStore(a_file).prepare()
    store = StateStore(a_file / "state")
    store.prepare()
    assert store.write_failure is not None and store.write_failure.reason == "Not a directory"
    assert store.load_mission() is None and store.load_params() == {}
    assert store.load_signing_timestamp() == 0
    assert not store.save_mission(items(1)) and not store.save_signing_timestamp(5)
    ready = StateStore(tmp_path / "fine")
    ready.prepare()
    assert ready.write_failure is None and list(ready.directory.iterdir()) == []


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


@pytest.mark.slow
def test_the_runtime_runs_on_when_saving_fails(p_controller_onnx: Path, tmp_path: Path) -> None:
    """mission.json turned into a directory under the running runtime: the upload is still
    accepted and flown from memory, the GCS gets one STATUSTEXT and stderr one line, a second
    upload gets neither, and no temporary file is left. A restart then refuses the state it
    cannot read (exit 2) rather than flying without it."""
    state = tmp_path / "state"
    gcs = Gcs()
    sim_port = free_udp_port()
    proc = start_runtime(p_controller_onnx, sim_port, gcs.port, "--state-dir", str(state))
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        (state / "mission.json").mkdir()
        assert gcs.upload([(2.0, 0.0)]) == 0  # the warning came just before the ACK
        assert any(m.get_type() == "STATUSTEXT" and "Persistence off" in m.text for m in gcs.seen)
        assert gcs.upload([(1.0, 0.0), (2.0, 1.0)]) == 0
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        gcs.mav.mission_request_list_send(1, 1, 0)
        assert gcs.wait("MISSION_COUNT").count == 2  # the vehicle has it, in memory
    finally:
        code, _, err = stop(proc)
        gcs.close()
    assert code == 0, err
    texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
    assert texts.count("Persistence off: Is a directory") == 1, texts
    assert err.count("cannot write") == 1 and "persistence is off" in err, err
    assert sorted(p.name for p in state.iterdir()) == ["mission.json"]  # no temporary files
    again = start_runtime(p_controller_onnx, sim_port, free_udp_port(), "--state-dir", str(state))
    _, err = again.communicate(timeout=60)
    code = again.returncode
    assert code == 2 and "cannot read" in err and "mission.json" in err, err


@pytest.mark.slow
def test_the_runtime_starts_without_persistence_when_the_state_dir_cannot_be_made(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """--state-dir below a regular file (mkdir fails with ENOTDIR, as root too): the runtime
    starts, warns once, and takes commands."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    gcs = Gcs()
    state = blocker / "state"
    proc = start_runtime(p_controller_onnx, free_udp_port(), gcs.port, "--state-dir", str(state))
    try:
        gcs.wait("STATUSTEXT", lambda m: m.text == "Persistence off: Not a directory", 60)
        assert gcs.upload([(2.0, 0.0)]) == 0
    finally:
        code, _, err = stop(proc)
        gcs.close()
    assert code == 0 and err.count(f"cannot write {state}: Not a directory") == 1, err


@pytest.mark.slow
def test_the_runtime_restores_the_fence_before_the_rally_points_it_judges(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """Saved fence and rally points come back at start (the fence first: it judges the rally
    points), and a saved rally point the saved fence forbids stops the start (exit 2)."""
    state = tmp_path / "state"
    store = StateStore(state)
    store.prepare()
    lat, lon = to_e7(0.0, 0.0)
    circle = MissionItem(seq=0, frame=3, command=5003, param1=5.0, x=lat, y=lon, mission_type=1)
    inside, outside = to_e7(2.0, 2.0), to_e7(8.0, 0.0)
    store.save_fence([circle])
    store.save_rally([MissionItem(seq=0, frame=3, command=5100, x=inside[0], y=inside[1],
                                  mission_type=2)])  # fmt: skip
    gcs = Gcs()
    proc = start_runtime(p_controller_onnx, free_udp_port(), gcs.port, "--state-dir", str(state))
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        for mission_type in (1, 2):
            gcs.mav.mission_request_list_send(1, 1, mission_type)
            count = gcs.wait("MISSION_COUNT", lambda m, t=mission_type: m.mission_type == t)
            assert count.count == 1
    finally:
        code, _, err = stop(proc)
        gcs.close()
    assert code == 0 and "Restored fence: 1 items" in err and "Restored rally points" in err, err
    store.save_rally([MissionItem(seq=0, frame=3, command=5100, x=outside[0], y=outside[1],
                                  mission_type=2)])  # fmt: skip
    again = start_runtime(p_controller_onnx, free_udp_port(), free_udp_port(), "--state-dir",
                          str(state))  # fmt: skip
    _, err = again.communicate(timeout=60)
    assert again.returncode == 2 and "rally.json: saved rally points refused (DENIED)" in err, err
