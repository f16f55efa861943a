"""Onboard logs over real UDP: the real runtime writes one log per arming, and the real
`ppmc-gcs logs` lists, downloads (LOG_REQUEST_DATA / LOG_DATA) and erases them; pymavlink's
own readers (mavutil, mavlogdump.py) parse the downloaded file. The store's bounds, bad
requests and a lossy download are unit tests (``tests/runtime/test_logs.py``)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocols.mavlink import mavlink2
from sim_vehicle.stack import free_udp_port
from tests.ground_station.helpers import BIN, SimulatedRover, run_gcs

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = [pytest.mark.slow, pytest.mark.sim]


def gcs(port: int, sim: SimulatedRover, *args: str, expect: int = 0) -> str:
    done = run_gcs(port, *args, timeout_s=60.0)
    if done.returncode != expect:
        raise AssertionError(
            f"ppmc-gcs {' '.join(args)} exited {done.returncode}, expected {expect}\n"
            f"{done.stdout}\n{done.stderr}\n{sim.logs()}"
        )
    return done.stdout + done.stderr


def test_a_log_per_arming_is_listed_downloaded_parsed_and_erased(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    port, log_dir = free_udp_port(), tmp_path / "logs"
    with SimulatedRover(
        p_controller_onnx, port, tmp_path, runtime_args=("--log-dir", str(log_dir))
    ) as sim:
        for _ in range(2):
            gcs(port, sim, "arm")
            time.sleep(1.0)
            gcs(port, sim, "disarm")
        listing = gcs(port, sim, "logs", "list")
        rows = [line.split() for line in listing.splitlines() if "bytes" in line]
        assert [r[0] for r in rows] == ["1", "2"], listing
        on_disk = sorted(log_dir.glob("*.tlog"))
        assert [p.name for p in on_disk] == ["00001.tlog", "00002.tlog"]
        assert int(rows[0][1]) == on_disk[0].stat().st_size

        got = tmp_path / "one.tlog"
        out = gcs(port, sim, "logs", "get", "1", str(got))
        assert got.read_bytes() == on_disk[0].read_bytes(), out
        print(f"\n{out.strip()}")
        missing = gcs(port, sim, "logs", "get", "9", expect=1)
        assert "no log 9" in missing and "1, 2" in missing

        erased = gcs(port, sim, "logs", "erase")
        assert "erased 2 logs" in erased
        assert "(no logs)" in gcs(port, sim, "logs", "list")
        assert list(log_dir.glob("*.tlog")) == []
        sim.check_alive()

    # pymavlink reads the log: what the vehicle received and sent, and its own records.
    log = mavutil.mavlink_connection(str(got), dialect="common")
    seen: list[tuple[str, int, int]] = []
    servo = []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        seen.append((msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent()))
        if msg.get_type() == "SERVO_OUTPUT_RAW":
            servo.append((msg.servo1_raw, msg.servo3_raw))
    kinds = {k for k, _, _ in seen}
    # The log starts with the command that armed (from ppmc-gcs, system 255) ...
    assert seen[0][:2] == ("COMMAND_LONG", 255), seen[:5]
    assert ("COMMAND_ACK", 1, 1) in seen and ("HEARTBEAT", 1, 1) in seen
    # ... and holds, once per control period, the state acted on and the wheel command.
    for kind in ("SERVO_OUTPUT_RAW", "LOCAL_POSITION_NED", "ATTITUDE", "ESTIMATOR_STATUS"):
        assert (kind, 1, mavlink2.MAV_COMP_ID_LOG) in seen, kind
    assert len(servo) >= 5 and set(servo) == {(1500, 1500)}  # armed in HOLD: neutral
    assert "SETUP_SIGNING" not in kinds and "LOG_DATA" not in kinds
    dump = subprocess.run(
        [sys.executable, str(BIN / "mavlogdump.py"), "--types", "COMMAND_ACK", str(got)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert dump.returncode == 0 and "COMMAND_ACK" in dump.stdout, dump.stderr
