"""ppmc-sim as a process over real UDP, and ppmc-sitl's process handling."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from protocols.geo import zyx_rotation
from protocols.sensors import GroundScan, SensorReading, ground_scan_points
from protocols.sitl_json import ServoPacket, StateReply, readings_from_json
from runtime.vehicle_link import state_from_ned, state_from_reply
from sim_vehicle.stack import REPO, Gcs, start_sim, stop
from sim_vehicle.stack import child_env as _env
from sim_vehicle.terrain import load_terrain


class Client:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(5.0)
        self.address = ("127.0.0.1", port)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.address)

    def frame(self, count: int, left: float = 0.0, right: float = 0.0, rate: int = 10) -> bytes:
        self.send(ServoPacket.from_commands(left, right, rate, count).encode())
        return self.sock.recv(65536)

    def no_reply(self, timeout_s: float = 0.3) -> bool:
        self.sock.settimeout(timeout_s)
        try:
            self.sock.recv(65536)
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(5.0)
        return False


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Client, Path, list[str]]]:
    log = tmp_path_factory.mktemp("sim") / "path.csv"
    proc, port = start_sim(
        "--map", "1", "--log", str(log), "--start-x", "1", "--start-yaw", "0.5", "--send-truth"
    )  # fmt: skip
    result: list[str] = []
    yield Client(port), log, result
    code, _, err = stop(proc)
    assert code == 0
    assert "3 bad packets" in err, err  # the three of test_bad_packets_are_counted_and_ignored


def test_lockstep_steps_resends_and_resets(sim: tuple[Client, Path, list[str]]) -> None:
    client = sim[0]
    first = StateReply.decode(client.frame(1))
    assert first.timestamp_s == pytest.approx(0.1)
    start = state_from_reply(first)
    assert start.position_m[:2] == pytest.approx((1.0, 0.0), abs=0.05)
    assert start.yaw_rad == pytest.approx(0.5, abs=0.05)
    assert client.frame(2, 1.0, 1.0) != client.frame(3, 1.0, 1.0)
    again = client.frame(3, -1.0, 1.0)  # a resend: same answer, no step, commands ignored
    assert StateReply.decode(again).timestamp_s == pytest.approx(0.3)
    fast = StateReply.decode(client.frame(4, 1.0, 1.0, rate=50))
    assert fast.timestamp_s == pytest.approx(0.32)
    for count in range(5, 40):
        moved = state_from_reply(StateReply.decode(client.frame(count, 1.0, 1.0)))
    # Straight ahead along yaw 0.5 at up to 0.2 m/s for ~3.7 s.
    dx, dy = moved.position_m[0] - start.position_m[0], moved.position_m[1] - start.position_m[1]
    assert 0.4 < math.hypot(dx, dy) < 0.8
    assert math.atan2(dy, dx) == pytest.approx(0.5, abs=0.15)
    assert moved.wheel_speeds_rad_s == pytest.approx((2.0,) * 4, abs=0.2)
    # frame_count going backwards: the autopilot restarted, so the rover starts over.
    restarted = state_from_reply(StateReply.decode(client.frame(1)))
    assert restarted.time_s == pytest.approx(0.1)
    assert restarted.position_m[:2] == pytest.approx(start.position_m[:2], abs=1e-6)


def _frames(port: int, n: int) -> list[bytes]:
    client = Client(port)
    return [client.frame(count, 0.5, 1.0) for count in range(1, n + 1)]


def test_without_send_truth_a_reply_carries_the_sensors_and_no_exact_state() -> None:
    runs = {}
    for seed in ("7", "7", "8"):
        proc, port = start_sim("--map", "1", "--sensor-seed", seed)
        try:
            runs.setdefault(seed, []).append(_frames(port, 30))
        finally:
            assert stop(proc)[0] == 0
    replies = [json.loads(raw) for raw in runs["7"][0]]
    for obj in replies:
        assert not {"position", "velocity", "attitude", "ppmc_state"} & set(obj)
        assert StateReply.decode(json.dumps(obj)).has_truth is False
    readings = [readings_from_json(obj["ppmc_sensors"])[0] for obj in replies]
    # 100 Hz IMU and encoders (the first frame also holds the sample at reset), 10 Hz RTK fixes
    assert [len(r) for r in readings] == [11] + [10] * 29
    imu = [x.imu for frame in readings for x in frame if x.imu is not None]
    assert len(imu) == 301 and replies[-1]["imu"]["gyro"][0] == imu[-1].gyro_rad_s[0]
    fixes = [x.fix for frame in readings for x in frame if x.fix is not None]
    assert 28 <= len(fixes) <= 30 and all(f.std_m == 0.015 for f in fixes)
    # The noise is the seed's: the same seed gives the same bytes, another seed other bytes.
    assert runs["7"][0] == runs["7"][1] and runs["7"][0] != runs["8"][0]


def test_paper_sends_the_exact_ground_scan_beside_the_exact_state() -> None:
    """paper has no sensors: a reply's one reading is the exact ground scan at the exact state
    (what the env observes there), for a policy that observes the ground ahead."""
    proc, port = start_sim("--map", "3", "--sim-profile", "paper", "--start-x", "2")
    try:
        replies = _frames(port, 5)
    finally:
        assert stop(proc)[0] == 0
    terrain = load_terrain("3")
    for raw in replies:
        exact = state_from_reply(StateReply.decode(raw))
        (reading,), dropped = readings_from_json(json.loads(raw)["ppmc_sensors"])
        scan = GroundScan(
            exact.time_s, tuple(terrain.scan(exact.position_m, ground_scan_points(exact)))
        )
        assert dropped == 0 and reading == SensorReading(exact.time_s, ground=scan)
        assert max(map(abs, scan.heights_m)) > 0.01  # Map 3 is not flat there


def test_frame_rates_round_to_whole_physics_steps(sim: tuple[Client, Path, list[str]]) -> None:
    client = sim[0]
    t0 = StateReply.decode(client.frame(100)).timestamp_s
    t1 = StateReply.decode(client.frame(101, rate=30)).timestamp_s  # 33.3 ms -> 7 steps
    assert t1 - t0 == pytest.approx(0.035)


def test_reply_fields_agree_with_the_exact_state(sim: tuple[Client, Path, list[str]]) -> None:
    client = sim[0]
    for count in range(200, 215):
        raw = client.frame(count, 0.3, 1.0)
    reply = StateReply.decode(raw)
    exact, from_ned = state_from_reply(reply), state_from_ned(reply)
    assert json.loads(raw)["ppmc_state"]["yaw_rad"] == exact.yaw_rad
    vectors = ("position_m", "velocity_world_m_s", "velocity_body_m_s")
    vectors += ("angular_velocity_body_rad_s", "wheel_speeds_rad_s", "wheel_torques_nm")
    for name in vectors:
        assert getattr(from_ned, name) == pytest.approx(getattr(exact, name), abs=1e-9), name
    for name in ("roll_rad", "pitch_rad", "yaw_rad"):
        assert getattr(from_ned, name) == pytest.approx(getattr(exact, name), abs=1e-9), name
    # Specific force: about 1 g "up" in body FRD, i.e. negative z, for a rover on the ground.
    assert reply.accel_body_m_s2[2] == pytest.approx(-9.81, abs=3.0)


def test_ned_attitude_is_the_same_rotation() -> None:
    rng = np.random.default_rng(0)
    swap = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])  # ENU -> NED
    flip = np.diag([1, -1, -1])  # FRD -> FLU
    for roll, pitch, yaw in rng.uniform(-1.2, 1.2, (20, 3)):
        enu = np.array(zyx_rotation(roll, pitch, yaw))
        ned = np.array(zyx_rotation(roll, -pitch, math.pi / 2 - yaw))
        np.testing.assert_allclose(ned, swap @ enu @ flip, atol=1e-12)


def test_bad_packets_are_counted_and_ignored(sim: tuple[Client, Path, list[str]]) -> None:
    client = sim[0]
    client.send(b"\x00\x01garbage")
    assert client.no_reply()
    client.send(ServoPacket.from_commands(0, 0, 10, 300).encode()[:-2])  # truncated
    assert client.no_reply()
    client.send(ServoPacket(0, 301, (1500,) * 16).encode())  # frame rate 0
    assert client.no_reply()
    assert StateReply.decode(client.frame(302)).timestamp_s > 0  # still serving


def test_log_and_exit_report(sim: tuple[Client, Path, list[str]]) -> None:
    client, log = sim[0], sim[1]
    client.frame(400, 1.0, -1.0)
    time.sleep(0.1)
    lines = log.read_text().splitlines()
    assert lines[0] == "time_s,x_m,y_m,z_m,yaw_rad,left_rad_s,right_rad_s"
    assert lines[1].startswith("0.000,")  # the reset row
    assert [float(v) for v in lines[-1].split(",")[5:]] == [2.0, -2.0]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


@pytest.mark.slow
def test_waits_for_fast_frames_spinning_and_for_slow_ones_asleep() -> None:
    """Lockstep frames that come quickly are awaited busy (Bullet runs slower on a CPU that
    was just woken); once a frame took longer than --busy-poll-ms the sim blocks again."""
    proc, port = start_sim("--map", "flat", "--busy-poll-ms", "200")
    try:
        client = Client(port)
        client.frame(1)
        time.sleep(0.5)  # slower than 200 ms: the next wait blocks
        client.frame(2)
        before = _cpu_s(proc.pid)
        time.sleep(1.0)
        asleep_s = _cpu_s(proc.pid) - before
        client.frame(3)  # answered at once after the last: the next wait spins
        client.frame(4)
        before = _cpu_s(proc.pid)
        time.sleep(0.15)
        spinning_s = _cpu_s(proc.pid) - before
    finally:
        stop(proc)
    assert asleep_s < 0.1, asleep_s
    assert spinning_s > 0.05, spinning_s


def test_bad_arguments_exit_with_one_line() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--map", "9"],
        capture_output=True, text=True, env=_env(), cwd=REPO, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("ppmc-sim: ")
    off_map = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--map", "1", "--port", "0", "--start-x", "99"],
        capture_output=True, text=True, env=_env(), cwd=REPO, timeout=60,
    )  # fmt: skip
    assert off_map.returncode == 2 and "not on map" in off_map.stderr


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purposes (its parent has not reaped it yet).
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


@pytest.mark.slow
def test_sitl_runs_both_and_stops_both_on_ctrl_c(p_controller_onnx: Path) -> None:
    gcs = Gcs()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.sitl", "--map", "2", "--model", str(p_controller_onnx),
         "--gcs", f"udpout:127.0.0.1:{gcs.port}"],
        env=_env(), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        assert hb.type == 10
        children = _children(proc.pid)
        assert len(children) == 2
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        assert not any(_alive(c) for c in children)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
        gcs.close()
