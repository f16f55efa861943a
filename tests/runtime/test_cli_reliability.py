"""Process-level reliability: the link failsafe's reaction time with a real simulator that
stops answering, and every CLI's answer to bad arguments and files (one line, non-zero)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocols.contract import PolicyContract
from protocols.mavlink import mavlink2
from sim_vehicle.stack import REPO, stack
from sim_vehicle.stack import child_env as _env
from tests.policy_fixture import p_controller_model

STATUSTEXT_LINK_LOST = "Failsafe: vehicle link lost"


@pytest.mark.slow
@pytest.mark.sim
def test_link_failsafe_reaction_with_a_frozen_simulator(p_controller_onnx: Path) -> None:
    """SIGSTOP the simulator mid-mission; the runtime must report the failsafe (and HOLD)
    within 1.5 x FS_LINK_TIMEOUT (0.75 s) plus scheduling slack of one control period."""
    with stack(p_controller_onnx, ("--map", "flat"), ("--realtime",)) as (gcs, results):
        assert gcs.upload([(6.0, 0.0)]) == 0
        assert gcs.command(400, 1) == 0
        assert gcs.command(176, 1, 10) == 0
        gcs.wait("HEARTBEAT", lambda m: m.custom_mode == 10 and m.base_mode & 128)
        time.sleep(0.5)  # driving
        sim_pid = _sim_pid(results["sim_port"])
        os.kill(sim_pid, signal.SIGSTOP)
        frozen = time.monotonic()
        try:
            text = gcs.wait("STATUSTEXT", lambda m: STATUSTEXT_LINK_LOST in m.text, timeout_s=10)
            reaction = time.monotonic() - frozen
            hold = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        finally:
            os.kill(sim_pid, signal.SIGCONT)
        print(f"\nvehicle link (FS_LINK_TIMEOUT 0.5 s), real processes: reaction {reaction:.3f} s")
        assert text.severity == 2 and hold.custom_mode == 4 and hold.system_status == 5
        assert reaction <= 0.75 + 0.1


def _sim_pid(port: int) -> int:
    """The ppmc-sim child listening on ``port`` (found through /proc: ours, by its port)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sim_vehicle.cli" in cmd and entry.stat().st_uid == os.getuid():
            fds = entry / "fd"
            try:
                inodes = {os.readlink(fds / fd) for fd in os.listdir(fds)}
            except OSError:
                continue
            if _socket_inode(port) in inodes:
                return int(entry.name)
    raise AssertionError(f"no ppmc-sim on port {port}")


def _socket_inode(port: int) -> str:
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port:
            return f"socket:[{fields[9]}]"
    raise AssertionError(f"port {port} not bound")


def run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, text=True, env=_env(),
        cwd=REPO, timeout=60,
    )  # fmt: skip


def one_line_error(proc: subprocess.CompletedProcess[str], prog: str) -> str:
    assert proc.returncode != 0, proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr, proc.stderr
    reason = lines[-1]
    assert reason.startswith(f"{prog}: "), proc.stderr
    # argparse adds its usage line above the reason; our own checks print the reason alone
    assert len(lines) == 1 or lines[0].startswith("usage:"), proc.stderr
    return reason


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import onnx

    d = tmp_path_factory.mktemp("bad")
    junk = d / "junk.onnx"
    junk.write_bytes(b"not a model")
    v9 = d / "v9.onnx"
    model = p_controller_model()
    onnx.helper.set_model_props(
        model, PolicyContract().to_metadata() | {"ppmc.layout_version": "9"}
    )
    onnx.save(model, str(v9))
    shape = d / "shape.onnx"
    onnx.save(p_controller_model(obs_size=29), str(shape))
    open_key = d / "open.key"
    open_key.write_text("passphrase\n")
    open_key.chmod(0o644)
    a_file = d / "file"
    a_file.write_text("")
    return {"junk": junk, "v9": v9, "shape": shape, "open_key": open_key, "file": a_file}


@pytest.mark.slow
def test_runtime_refuses_bad_models_keys_and_arguments(
    p_controller_onnx: Path, bad_files: dict[str, Path]
) -> None:
    model = str(p_controller_onnx)
    cases = [
        (["--model", str(bad_files["junk"])], "not a loadable ONNX model"),
        (["--model", str(bad_files["v9"])], "version 9 is not supported"),
        (["--model", str(bad_files["shape"])], "needs [batch, 20]"),
        (["--model", "/nonexistent.onnx"], "does not exist"),
        (["--model", model, "--signing-key", str(bad_files["open_key"])], "chmod 600"),
        (["--model", model, "--state-dir", str(bad_files["file"])], "--state-dir"),
        (["--model", model, "--vehicle", "nohost"], "HOST:PORT"),
        (["--model", model, "--home", "1,2,3,4"], "--home"),
        (["--model", model, "--gcs", "carrier-pigeon"], "pymavlink URL"),
        (["--model", model, "--bogus"], "unrecognized arguments"),
    ]
    for args, why in cases:
        reason = one_line_error(run("runtime.cli", *args), "ppmc-runtime")
        assert why in reason, (args, reason)
        assert "passphrase" not in reason


@pytest.mark.slow
def test_sim_sitl_and_gcs_refuse_bad_arguments(
    p_controller_onnx: Path, bad_files: dict[str, Path]
) -> None:
    assert "map" in one_line_error(run("sim_vehicle.cli", "--map", "9"), "ppmc-sim")
    assert "port" in one_line_error(
        run("sim_vehicle.cli", "--map", "1", "--port", "70000"), "ppmc-sim"
    )
    sitl = ["--model", str(p_controller_onnx)]
    assert "map" in one_line_error(run("sim_vehicle.sitl", *sitl, "--map", "9"), "ppmc-sitl")
    assert "does not exist" in one_line_error(
        run("sim_vehicle.sitl", "--map", "1", "--model", "/nope.onnx"), "ppmc-sitl"
    )
    assert "chmod 600" in one_line_error(
        run("ground_station.cli", "--signing-key", str(bad_files["open_key"]), "download"),
        "ppmc-gcs",
    )
    assert "retries" in one_line_error(
        run("ground_station.cli", "--retries", "-1", "download"), "ppmc-gcs"
    )


@pytest.mark.parametrize(
    ("module", "options"),
    [
        (
            "runtime.cli",
            [
                "--gcs",
                "--vehicle",
                "--home",
                "--state-dir",
                "--signing-key",
                "--accept-signing-setup",
            ],
        ),
        ("sim_vehicle.cli", ["--host", "--port", "--start-x"]),
        (
            "sim_vehicle.sitl",
            ["--gcs", "--state-dir", "--signing-key", "--accept-signing-setup", "--start-yaw"],
        ),
        ("ground_station.cli", ["--connect", "--timeout", "--retries", "--signing-key"]),
    ],
)
def test_help_shows_defaults(module: str, options: list[str]) -> None:
    proc = run(module, "--help")
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    for option in options:
        after = text.split(option, 2)[-1][:400]  # its help entry (the last mention)
        assert "default" in after, (option, after)


@pytest.mark.slow
def test_bad_sensor_replies_are_refused_with_counts_and_the_vehicle_keeps_running(
    p_controller_onnx: Path,
) -> None:
    """A vehicle backend that answers the real runtime over UDP with sensor replies gone bad:
    null and non-number fields, parts of the wrong shape, readings whose time goes backwards, a
    JSON NaN token. The runtime keeps running (heartbeats, no exit), counts what it refused, and
    its estimate of the rover at rest is not poisoned."""
    import json
    import socket

    from protocols.sensors import EncoderReading, ImuReading, PositionFix, SensorReading
    from protocols.sitl_json import SENSORS_KEY, ServoPacket, StateReply, readings_to_json
    from sim_vehicle.stack import Gcs, start_runtime, stop

    backend = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    backend.bind(("127.0.0.1", 0))
    backend.settimeout(10)
    gcs = Gcs()
    runtime = start_runtime(p_controller_onnx, backend.getsockname()[1], gcs.port)
    try:
        count, frame = None, 0
        while frame < 40:
            data, sender = backend.recvfrom(65536)
            packet = ServoPacket.decode(data)
            resend = packet.frame_count == count  # the last reply was refused: a good one now
            if not resend:
                count, frame = packet.frame_count, frame + 1
            t0 = (frame - 1) * 0.1
            readings = [
                SensorReading(
                    round(t0 + k * 0.01, 6),
                    imu=ImuReading(round(t0 + k * 0.01, 6), (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)),
                    encoders=EncoderReading(round(t0 + k * 0.01, 6), (0.0,) * 4),
                    fix=PositionFix(round(t0, 6), (0.0, 0.0, 0.1), 0.015) if k == 10 else None,
                )
                for k in range(1, 11)
            ]
            wire = readings_to_json(readings)
            if frame % 5 == 0:
                wire[3]["imu"]["gyro_rad_s"] = [None, "x", 0.0]  # NaN for the estimator
            if frame % 7 == 0:
                wire[4]["imu"] = {"time_s": wire[4]["time_s"], "gyro_rad_s": [0.0]}  # wrong shape
            if frame % 9 == 0:
                wire.append(json.loads(json.dumps(wire[0])))  # a reading from the past
            reply = StateReply(round(t0 + 0.1, 6), (0.0, 0.0, 0.0), (0.0, 0.0, -9.81),
                               extra={SENSORS_KEY: wire}).encode()  # fmt: skip
            if frame == 20 and not resend:  # a JSON NaN token: the whole reply is refused
                reply = reply.replace(b'"accel_body":[0.0', b'"accel_body":[NaN', 1)
            backend.sendto(reply, sender)
        alive = runtime.poll() is None
        beat = gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        position = gcs.wait("LOCAL_POSITION_NED", lambda m: True, timeout_s=5)
    finally:
        code, _, err = stop(runtime)
        backend.close()
        gcs.close()
    assert alive and code == 0 and beat.system_status != mavlink2.MAV_STATE_EMERGENCY
    assert abs(position.x) < 0.05 and abs(position.y) < 0.05  # at rest at the origin
    assert "malformed sensor parts dropped" in err
    counts = err.split("estimator:", 1)[1]
    # every 5th frame a NaN gyro, every 7th an IMU part dropped, every 9th a reading from the past
    for reason in ("imu_nan 8", "imu_missing 5", "now_backwards 4"):
        assert reason in counts, err
