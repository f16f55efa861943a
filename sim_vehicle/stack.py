"""Real ppmc-sim / ppmc-runtime processes and a plain pymavlink GCS, for tests and benchmarks.

The processes are started as subprocesses (``python -m sim_vehicle.cli``, ``python -m
runtime.cli``); the runtime is never imported here. The GCS uses pymavlink directly
(MISSION_COUNT / MISSION_ITEM_INT / COMMAND_LONG), not the project's own ``protocols.mission``
client, so what drives the vehicle through it is checked against the wire protocol rather than
against our reading of it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: it reads it then
import numpy as np
import numpy.typing as npt
from pymavlink import mavutil

from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import mavlink2
from protocols.sitl_json import command_to_pwm, pwm_to_command

REPO = Path(__file__).resolve().parents[1]
"""The checkout this module runs from: the children's working directory and first import path."""
GCS_SYSTEM_ID, GCS_COMPONENT_ID = 255, 190


@cache
def _state_homes() -> tempfile.TemporaryDirectory[str]:
    """The folder of this process's children's state folders, removed when it exits."""
    return tempfile.TemporaryDirectory(prefix="ppmc-state-")


def child_env() -> dict[str, str]:
    """The children's environment. Each call gets a fresh empty XDG_STATE_HOME, so a runtime
    never restores a mission or key that another run left in ~/.local/state/ppmc; all of them
    lie in one temporary folder that goes when this process does."""
    state_home = tempfile.mkdtemp(dir=_state_homes().name)
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1", XDG_STATE_HOME=state_home)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start_sim(*args: str) -> tuple[subprocess.Popen[str], int]:
    """Start ``ppmc-sim --port 0 ARGS`` and return it with the port it bound."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", "--port", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
        cwd=REPO,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if "listening on udp" in line:
            return proc, int(line.rsplit(":", 1)[1])
    proc.kill()
    raise RuntimeError(f"ppmc-sim did not start: {proc.communicate()[1][-2000:]}")


def start_runtime(model: Path, sim_port: int, gcs_port: int, *args: str) -> subprocess.Popen[str]:
    """Start ``ppmc-runtime`` on a simulator's port. Unless ``args`` say otherwise
    (``--start-yaw``, ``--state-source``) it starts at heading 0, ``start_sim``'s default."""
    if "--start-yaw" not in args and "--state-source" not in args:
        args = ("--start-yaw", "0.0", *args)
    command = [sys.executable, "-m", "runtime.cli", "--model", str(model)]
    command += ["--vehicle", f"127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{gcs_port}"]
    return subprocess.Popen(
        [*command, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
        cwd=REPO,
    )


def stop(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> tuple[int, str, str]:
    """SIGTERM, wait; returns (exit code, stdout, stderr). Kills if it does not stop."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"process did not stop on SIGTERM: {err[-2000:]}") from None
    return proc.returncode, out, err


def to_e7(x_m: float, y_m: float) -> tuple[int, int]:
    """degE7 (lat, lon) of a local ENU point around the runtime's default home."""
    lat, lon, _ = DEFAULT_ORIGIN.from_enu(x_m, y_m)
    return round(lat * 1e7), round(lon * 1e7)


def as_flown(x_m: float, y_m: float) -> tuple[float, float]:
    """Where the vehicle puts a waypoint uploaded as degE7: ~1 cm of quantization."""
    lat_e7, lon_e7 = to_e7(x_m, y_m)
    x, y, _ = DEFAULT_ORIGIN.to_enu(lat_e7 / 1e7, lon_e7 / 1e7, DEFAULT_ORIGIN.alt_m)
    return x, y


def as_commanded(action: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """What the vehicle applies for a policy action: each wheel command through 1 us PWM, in
    float64 as the simulator gets it (float32 would part the paths by mm within a minute: Bullet
    stops iterating at a residual threshold, which magnifies differences in the last bits)."""
    return np.array([pwm_to_command(command_to_pwm(float(a))) for a in np.asarray(action)])


class Gcs:
    """A minimal ground station, by default on a udpin socket of a free port; ``seen`` keeps
    every message received."""

    def __init__(self, url: str = "udpin:127.0.0.1:0", dialect: str = "common") -> None:
        self.conn: Any = mavutil.mavlink_connection(
            url,
            source_system=GCS_SYSTEM_ID,
            source_component=GCS_COMPONENT_ID,
            dialect=dialect,
        )
        self.port: int = self.conn.port.getsockname()[1]
        self.seen: list[Any] = []
        self._last_heartbeat = 0.0

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def pump(self, timeout_s: float = 0.05) -> list[Any]:
        """Receive for up to ``timeout_s``; sends our own 1 Hz heartbeat while at it."""
        now = time.monotonic()
        # udpin: only once someone was heard (there is no address to send to before)
        if now - self._last_heartbeat >= 1.0 and (self.conn.clients or not self.conn.udp_server):
            self._last_heartbeat = now
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        got = []
        while msg is not None:
            if msg.get_type() != "BAD_DATA":
                got.append(msg)
            msg = self.conn.recv_match(blocking=False)
        self.seen += got
        return got

    def wait(
        self, kind: str, condition: Callable[[Any], bool] = lambda m: True, timeout_s: float = 20
    ) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.pump():
                if msg.get_type() == kind and condition(msg):
                    return msg
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def command(self, command: int, *params: float, timeout_s: float = 10) -> int:
        """COMMAND_LONG to the vehicle; returns the COMMAND_ACK result."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        assert (ack.target_system, ack.target_component) == (GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        return int(ack.result)

    def upload(self, waypoints_xy_m: list[tuple[float, float]], timeout_s: float = 20) -> int:
        """Upload NAV_WAYPOINTs (local ENU around the default home); returns the ack type."""
        items = [to_e7(x, y) for x, y in waypoints_xy_m]
        self.mav.mission_count_send(1, 1, len(items), 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.pump():
                if msg.get_type() == "MISSION_REQUEST_INT":
                    lat, lon = items[msg.seq]
                    self.mav.mission_item_int_send(
                        1, 1, msg.seq, 3, 16, int(msg.seq == 0), 1, 0, 0, 0, 0, lat, lon, 0, 0
                    )
                elif msg.get_type() == "MISSION_ACK":
                    return int(msg.type)
        raise AssertionError("upload did not finish")

    def close(self) -> None:
        self.conn.close()


@contextmanager
def stack(
    model: Path, sim_args: tuple[str, ...] = (), runtime_args: tuple[str, ...] = ()
) -> Iterator[tuple[Gcs, dict[str, Any]]]:
    """ppmc-sim + ppmc-runtime + a GCS that has seen the first heartbeat. On exit both processes
    get SIGTERM; their (code, stdout, stderr) land in the dict under "sim" and "runtime".

    The runtime gets ``ppmc-sitl``'s options for the world ``sim_args`` name (its profile and
    start heading: ``sim_vehicle.sitl.runtime_arguments``) before ``runtime_args``."""
    from sim_vehicle.cli import _parser as sim_parser
    from sim_vehicle.profiles import profile_from_arguments
    from sim_vehicle.sitl import runtime_arguments

    parsed = sim_parser().parse_args(["--map", "1", *sim_args])
    world_args = runtime_arguments(profile_from_arguments(parsed), parsed.start_yaw)
    gcs = Gcs()
    sim, port = start_sim(*sim_args)
    runtime = start_runtime(model, port, gcs.port, *world_args, *runtime_args)
    results: dict[str, Any] = {"sim_port": port}
    try:
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=60)
        yield gcs, results
    finally:
        results["runtime"] = stop(runtime)
        results["sim"] = stop(sim)
        gcs.close()


def free_udp_port() -> int:
    """A port nothing listens on now; each caller takes its own so runs do not collide."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def rss_mb(pid: int) -> float | None:
    """VmRSS of a process in MB (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


Figure = tuple[str, str, str, bool | None]
"""One row of a benchmark's figures: name, value, target, and whether it passed (None: no
target)."""


def print_figures(rows: list[Figure]) -> None:
    """The benchmarks' figures as an aligned table: figure, value, target, pass."""
    width = max(len(r[0]) for r in rows)
    vwidth = max(12, *(len(r[1]) for r in rows))
    twidth = max(10, *(len(r[2]) for r in rows))
    print(f"{'figure':<{width}}  {'value':>{vwidth}}  {'target':>{twidth}}  pass")
    for name, value, target, ok in rows:
        verdict = "-" if ok is None else ("yes" if ok else "NO")
        print(f"{name:<{width}}  {value:>{vwidth}}  {target:>{twidth}}  {verdict}")
