"""The real `ppmc-gcs` CLI against a real simulated rover (ppmc-sim + ppmc-runtime), over UDP.

Every call is a separate `ppmc-gcs` process, as a user or a script would run it. Missions are
a few metres long so the whole file stays well under a minute or two on a 2-core CI machine.
Tests that drive use the runtime's --realtime pacing: in lockstep the rover finishes a short
mission before the next `ppmc-gcs` process has even started, and the point here is to watch
(and replace) a mission while it is being driven.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ground_station.link import EXIT_FAILED, EXIT_TIMEOUT, EXIT_USAGE
from ground_station.missions import local_mission
from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import RoverMode
from protocols.mission import MissionItem
from protocols.wpl import format_wpl, read_wpl
from sim_vehicle.stack import free_udp_port
from tests.ground_station.helpers import SimulatedRover, gcs_command, run_gcs

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = [pytest.mark.slow, pytest.mark.sim]

MISSIONS = Path(__file__).resolve().parents[2] / "configs" / "missions"
REACHED = re.compile(r"reached waypoint (\d+)/(\d+) \(seq \d+\) at (-?[\d.]+) m E, (-?[\d.]+) m N")
BOX_M = 0.75
"""The runtime's reach box is +-0.5 m; positions are from the last GLOBAL_POSITION_INT (4 Hz)."""


class Rover:
    def __init__(self, sim: SimulatedRover, port: int, workdir: Path) -> None:
        self.sim, self.port, self.workdir = sim, port, workdir
        self.killed = False

    def gcs(self, *args: str, expect: int = 0, timeout_s: float = 60.0) -> str:
        done = run_gcs(self.port, *args, timeout_s=timeout_s, cwd=self.workdir)
        if done.returncode != expect:
            raise AssertionError(
                f"ppmc-gcs {' '.join(args)} exited {done.returncode}, expected {expect}\n"
                f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}\n{self.sim.logs()}"
            )
        return done.stdout + done.stderr

    def stored_mission(self) -> list[MissionItem]:
        path = self.workdir / "stored.waypoints"
        self.gcs("download", str(path))
        return read_wpl(path)


def _rover(model: Path, tmp_path: Path, realtime: bool) -> Iterator[Rover]:
    port = free_udp_port()
    with SimulatedRover(model, port, tmp_path, realtime=realtime) as sim:
        rover = Rover(sim, port, tmp_path)
        yield rover
        if not rover.killed:
            sim.check_alive()  # a crash during the test is a failure even if the CLI coped


@pytest.fixture
def rover(p_controller_onnx: Path, tmp_path: Path) -> Iterator[Rover]:
    yield from _rover(p_controller_onnx, tmp_path, realtime=False)


@pytest.fixture
def realtime_rover(p_controller_onnx: Path, tmp_path: Path) -> Iterator[Rover]:
    yield from _rover(p_controller_onnx, tmp_path, realtime=True)


def same_mission(a: list[MissionItem], b: list[MissionItem]) -> bool:
    return [(i.frame, i.command, i.current, i.x, i.y, i.z) for i in a] == [
        (i.frame, i.command, i.current, i.x, i.y, i.z) for i in b
    ]


def reaches(output: str) -> list[tuple[int, int, float, float]]:
    return [(int(n), int(t), float(e), float(m)) for n, t, e, m in REACHED.findall(output)]


def near(east: float, north: float, target: tuple[float, float]) -> bool:
    return abs(east - target[0]) <= BOX_M and abs(north - target[1]) <= BOX_M


def test_upload_download_clear_round_trip(rover: Rover, tmp_path: Path) -> None:
    case4 = MISSIONS / "case4.waypoints"
    tlog = tmp_path / "upload.tlog"
    out = rover.gcs("--tlog", str(tlog), "upload", str(case4))
    assert "upload: 2/2 items" in out and "uploaded 2 items" in out

    assert same_mission(rover.stored_mission(), read_wpl(case4))
    table = rover.gcs("download").splitlines()
    rows = [line.split() for line in table if line.split()[:1] in (["0"], ["1"])]
    assert [r[3] for r in rows] == ["NAV_WAYPOINT", "NAV_WAYPOINT"]
    local = [float(v) for r in rows for v in r[7:9]]
    assert local == pytest.approx([0.0, 8.0, 3.0, 10.0], abs=0.02)

    # The tlog holds both directions in MAVProxy's format, readable by pymavlink.
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: Counter[tuple[int, str]] = Counter()
    while (msg := log.recv_match()) is not None:
        seen[(msg.get_srcSystem(), msg.get_type())] += 1
    assert seen[(255, "MISSION_COUNT")] >= 1 and seen[(255, "MISSION_ITEM_INT")] >= 2
    assert seen[(1, "HEARTBEAT")] >= 1 and seen[(1, "MISSION_ACK")] == 1

    assert "mission cleared" in rover.gcs("clear")
    assert rover.stored_mission() == []
    assert "(no mission stored on the vehicle)" in rover.gcs("download")


def test_bad_uploads_leave_the_stored_mission(rover: Rover, tmp_path: Path) -> None:
    rover.gcs("upload", "--local", "1,0 1,1")
    before = rover.stored_mission()
    assert len(before) == 2

    malformed = tmp_path / "malformed.waypoints"
    malformed.write_text(format_wpl(local_mission([(5.0, 5.0)], DEFAULT_ORIGIN)) + "1\t0\t3\n")
    out = rover.gcs("upload", str(malformed), expect=EXIT_USAGE)
    assert f"{malformed} line 3: expected 12 fields" in out

    # LOCAL_NED (frame 1) is valid MAVLink the rover cannot fly: the vehicle says why.
    local_frame = tmp_path / "local.waypoints"
    local_frame.write_text("QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t3.0\t4.0\t0\t1\n")
    out = rover.gcs("upload", str(local_frame), expect=EXIT_FAILED)
    assert "upload rejected by the vehicle: MAV_MISSION_UNSUPPORTED_FRAME" in out

    assert same_mission(rover.stored_mission(), before)


def test_rejected_commands_print_the_mav_result(rover: Rover) -> None:
    out = rover.gcs("start", expect=EXIT_FAILED)  # no mission stored yet
    assert "mission start rejected by the vehicle: MAV_RESULT_FAILED" in out
    out = rover.gcs("mode", "ACRO", expect=EXIT_FAILED)  # a Rover mode it does not implement
    assert "mode ACRO rejected by the vehicle: MAV_RESULT_UNSUPPORTED" in out
    out = rover.gcs("watch", "--timeout", "20", expect=EXIT_FAILED)
    assert "the vehicle has no mission" in out


def test_full_mission_with_mode_auto_and_watch(realtime_rover: Rover) -> None:
    """Straight ahead (the rover starts facing east): turning in place is slow in real time."""
    rover = realtime_rover
    points = [(2.0, 0.0), (3.5, 0.0)]
    rover.gcs("upload", "--local", " ".join(f"{e},{n}" for e, n in points))
    assert "mode AUTO" in rover.gcs("mode", "AUTO")  # disarmed: the mission waits for arming
    assert "armed" in rover.gcs("arm")
    out = rover.gcs("watch", "--timeout", "90", timeout_s=120)
    assert "mission complete" in out
    reached = reaches(out)
    assert [r[:2] for r in reached] == [(1, 2), (2, 2)], out
    for (_, _, east, north), target in zip(reached, points, strict=True):
        assert near(east, north, target), out
    assert "waypoint 2/2 (seq 1) active" in out and "m to go" in out


def test_mission_replaced_mid_drive_is_followed(realtime_rover: Rover) -> None:
    rover = realtime_rover
    rover.gcs("upload", "--local", "6,0")
    rover.gcs("arm")
    assert "mission started" in rover.gcs("start")
    out = rover.gcs("watch", "--timeout", "2", expect=EXIT_TIMEOUT)
    assert "watch timed out after 2 s, heading for waypoint 1/1" in out

    new = [(2.0, 0.0), (2.5, 0.0), (3.0, 0.0)]  # ends 3 m short of the first mission's point
    rover.gcs("upload", "--local", " ".join(f"{e},{n}" for e, n in new))
    out = rover.gcs("watch", "--timeout", "90", timeout_s=120)
    assert "mission complete" in out
    reached = reaches(out)
    assert reached and reached[-1][:2] == (3, 3), out
    for number, total, east, north in reached:
        assert total == 3 and near(east, north, new[number - 1]), out
    final = re.search(r"mission complete at (-?[\d.]+) m E, (-?[\d.]+) m N", out)
    assert final is not None, out
    assert near(float(final[1]), float(final[2]), new[-1]), out  # stopped there, not at 6 m


def test_watch_fails_on_a_vehicle_failsafe(realtime_rover: Rover) -> None:
    """Cutting the simulator mid-drive trips the runtime's link failsafe (STATUSTEXT CRITICAL)."""
    rover = realtime_rover
    rover.gcs("upload", "--local", "6,0")
    rover.gcs("arm")
    rover.gcs("start")
    watch = subprocess.Popen(
        [*gcs_command(), "--connect", f"udpin:127.0.0.1:{rover.port}", "watch", "--timeout", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert watch.stdout is not None
    lines = []
    for line in watch.stdout:
        lines.append(line)
        if "active" in line:
            break
    rover.sim.kill("sim")
    rover.killed = True
    started = time.monotonic()
    out = "".join(lines) + watch.stdout.read()
    code = watch.wait(timeout=30)
    assert code == EXIT_FAILED, out
    assert "vehicle reports: Failsafe: vehicle link lost" in out
    assert time.monotonic() - started < 15  # FS_LINK_TIMEOUT is 0.5 s


def _listen(port: int) -> Any:
    """pymavlink on the GCS port between two ppmc-gcs runs, to see where the rover went."""
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")


def _relax_link_failsafe(rover: Rover) -> None:
    """FS_LINK_TIMEOUT 5 s: a loaded 2-core CI machine can stall the simulator for half a
    second, which would HOLD the rover mid-test (the failsafe's own tests keep 0.5 s)."""
    conn = _listen(rover.port)
    try:
        conn.wait_heartbeat(timeout=10)  # udpin: learn the vehicle's address first
        for _ in range(10):
            conn.mav.param_set_send(1, 1, b"FS_LINK_TIMEOUT", 5.0, 9)
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
            if msg is not None and msg.param_id == "FS_LINK_TIMEOUT" and msg.param_value == 5:
                return
        raise AssertionError(f"FS_LINK_TIMEOUT not set\n{rover.sim.logs()}")
    finally:
        conn.close()


def _wait_at(rover: Rover, target: tuple[float, float], mode: int, timeout_s: float) -> None:
    """Until the vehicle reports ``mode`` and a LOCAL_POSITION_NED within BOX_M of ``target``."""
    conn = _listen(rover.port)
    try:
        _wait_on(conn, target, mode, timeout_s)
    except AssertionError as error:
        raise AssertionError(f"{error}\n{rover.sim.logs()}") from None
    finally:
        conn.close()


def _wait_on(conn: Any, target: tuple[float, float], mode: int, timeout_s: float) -> None:
    deadline, in_mode, at = time.monotonic() + timeout_s, False, False
    while time.monotonic() < deadline and not (in_mode and at):
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None or msg.get_srcSystem() != 1:
            continue
        if msg.get_type() == "HEARTBEAT":
            in_mode = msg.custom_mode == mode
        elif msg.get_type() == "LOCAL_POSITION_NED":
            at = near(msg.y, msg.x, target)
    assert in_mode and at, f"not at {target} in mode {mode} within {timeout_s} s ({in_mode}, {at})"


def test_goto_and_rally_then_mode_rtl(rover: Rover, tmp_path: Path) -> None:
    """A rally file as MAVProxy's `rally save` writes it (%f fields), `goto` E,N, then RTL."""
    _relax_link_failsafe(rover)
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(-1.0, 1.5)
    rally = tmp_path / "rally.txt"
    rally.write_text(
        "QGC WPL 110\n"
        f"0\t0\t3\t5100\t0.000000\t0.000000\t0.000000\t0.000000\t{lat:f}\t{lon:f}\t0.000000\t0\n"
    )
    assert "uploaded 1 rally points" in rover.gcs("rally", "upload", str(rally))
    saved = tmp_path / "saved.txt"
    rover.gcs("rally", "download", str(saved))
    (point,) = read_wpl(saved)
    assert (point.command, point.lat_deg, point.lon_deg) == (5100, round(lat, 6), round(lon, 6))
    assert "NAV_RALLY_POINT" in rover.gcs("rally", "download")

    out = rover.gcs("goto", "99,0", expect=EXIT_FAILED)  # off the map: nothing changes
    assert "goto rejected by the vehicle: MAV_RESULT_DENIED" in out
    for _ in range(20):  # the estimate needs its first fixes before a driving mode is taken
        done = run_gcs(rover.port, "goto", "2,1", cwd=tmp_path)
        if done.returncode == 0 or "TEMPORARILY_REJECTED" not in done.stderr:
            break
        time.sleep(0.5)
    assert done.returncode == 0, done.stderr
    assert "2.00 m east, 1.00 m north of home" in done.stdout
    rover.gcs("arm")
    _wait_at(rover, (2.0, 1.0), RoverMode.GUIDED, 60)
    assert "mode RTL" in rover.gcs("mode", "RTL")
    _wait_at(rover, (-1.0, 1.5), RoverMode.HOLD, 60)
    assert "rally cleared" in rover.gcs("rally", "clear")
    assert "(no rally points)" in rover.gcs("rally", "download")
