"""Real ``ppmc-gcs`` processes against a real ``ppmc-runtime`` through a lossy UDP proxy.

30 % of the datagrams are dropped each way, 10 % duplicated, 30 % delayed (reordered). Each
upload must either succeed with exactly the new mission stored, or fail with a one-line error
and a stored mission that is the previous one whole (or, when only the vehicle's final ACK and
every repeat of it were lost, the new one whole: the two-generals case); never a mix. The
stored mission is read from the runtime's state directory, which the runtime writes before it
sends the ACK, and checked once more over a clean link at the end. Downloads must return the
stored mission exactly or fail with a one-line error.

No simulator: mission transfers do not need vehicle states, and without one the runtime loop
still serves MAVLink (its link failsafe holds it in HOLD, which is irrelevant here).
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import pytest

from ground_station.missions import local_mission
from protocols.geo import DEFAULT_ORIGIN
from protocols.mission import MissionItem
from protocols.wpl import read_wpl, write_wpl
from runtime.persist import StateStore
from sim_vehicle.stack import free_udp_port, start_runtime, stop
from tests.ground_station.helpers import run_gcs
from tests.lossy_udp_proxy import LossyUdpProxy

pytestmark = pytest.mark.slow

LOSSY_ARGS = ("--reply-timeout", "0.3", "--retries", "8", "--plain")
RUNS = 10


def wire_view(items: list[MissionItem]) -> list[tuple[int, int, int, int, float]]:
    return [(i.frame, i.command, i.x, i.y, i.z) for i in items]


class LossyRover:
    def __init__(self, model: Path, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.gcs_port = free_udp_port()
        self.state = StateStore(tmp_path / "state")
        self.proxy = LossyUdpProxy(
            ("127.0.0.1", self.gcs_port), drop=0.3, duplicate=0.1, reorder=0.3, seed=7
        )
        self.proxy.__enter__()
        self.runtime = start_runtime(
            model, free_udp_port(), self.proxy.port, "--state-dir", str(self.state.directory)
        )

    def gcs(self, *args: str) -> tuple[int, str]:
        done = run_gcs(self.gcs_port, *LOSSY_ARGS, *args, timeout_s=120, cwd=self.tmp)
        return done.returncode, done.stderr.strip()

    def stored(self) -> list[MissionItem]:
        return self.state.load_mission() or []

    def close(self) -> str:
        self.proxy.close()
        return stop(self.runtime)[2]


@pytest.fixture
def lossy_rover(p_controller_onnx: Path, tmp_path: Path) -> Iterator[LossyRover]:
    rover = LossyRover(p_controller_onnx, tmp_path)
    try:
        yield rover
    finally:
        rover.close()


def mission_file(path: Path, rng: random.Random, n: int) -> list[MissionItem]:
    points = [(rng.uniform(-10, 10), rng.uniform(-10, 10)) for _ in range(n)]
    items = local_mission(points, DEFAULT_ORIGIN)
    write_wpl(path, items)
    return read_wpl(path)


def test_uploads_and_downloads_through_a_lossy_proxy(lossy_rover: LossyRover) -> None:
    rover, rng = lossy_rover, random.Random(3)
    uploads_ok = downloads_ok = 0
    for run in range(RUNS):
        previous = rover.stored()
        path = rover.tmp / f"m{run}.waypoints"
        new = mission_file(path, rng, n=6)
        code, err = rover.gcs("upload", str(path))
        stored = rover.stored()
        if code == 0:
            uploads_ok += 1
            assert wire_view(stored) == wire_view(new)
        else:
            print(f"\nupload {run} failed: {err}")
            assert code in (1, 3) and len(err.splitlines()) == 1, err
            assert err.startswith("ppmc-gcs: error: upload"), err
            assert wire_view(stored) in (wire_view(previous), wire_view(new))
    for run in range(RUNS):
        out = rover.tmp / f"down{run}.waypoints"
        code, err = rover.gcs("download", str(out))
        if code == 0:
            downloads_ok += 1
            assert wire_view(read_wpl(out)) == wire_view(rover.stored())
        else:
            assert code == 3 and len(err.splitlines()) == 1, err
    stats = rover.proxy.stats
    print(
        f"\nlossy UDP proxy (30 % drop each way, 10 % dup, 30 % reordered): uploads "
        f"{uploads_ok}/{RUNS} ok, downloads {downloads_ok}/{RUNS} ok; "
        f"{stats.dropped} datagrams dropped, {stats.duplicated} duplicated"
    )
    assert stats.dropped > 50 and stats.duplicated > 10  # the proxy really was lossy
    # The stored mission as the vehicle serves it over a clean link is the file's.
    rover.proxy.drop = rover.proxy.duplicate = rover.proxy.reorder = 0.0
    final = rover.tmp / "final.waypoints"
    code, err = rover.gcs("download", str(final))
    assert code == 0, err
    assert wire_view(read_wpl(final)) == wire_view(rover.stored())
    assert uploads_ok >= RUNS // 2 and downloads_ok >= RUNS // 2  # retries do their job
