"""MAVProxy, unmodified from PyPI, as the ground station of the real runtime + simulator.

MAVProxy is the reference ArduPilot GCS; if it can load a mission, arm, switch to AUTO and
see the mission through, the vehicle speaks MAVLink the way real ground stations expect
(seq-0 rule, mission_type echo, Rover mode numbers, COMMAND_ACK addressing).

MAVProxy reads console commands from stdin only in interactive mode (``--non-interactive``
stops reading stdin), so it runs interactive with stdin piped, in a temporary directory
(it writes ``mav.tlog`` there). It forwards everything the vehicle sends to ``--out``, where
this test listens with pymavlink: the checks are on what the vehicle itself reported.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

import ground_station  # noqa: F401  (MAVLink 2 before pymavlink.mavutil loads)
from ground_station.missions import local_mission
from protocols.geo import DEFAULT_ORIGIN
from protocols.mavlink import RoverMode, mavlink2
from protocols.wpl import read_wpl, write_wpl
from sim_vehicle.stack import free_udp_port
from tests.ground_station.helpers import BIN, SimulatedRover

from pymavlink import mavutil  # isort: skip

pytestmark = pytest.mark.slow


def mavproxy() -> Path:
    path = BIN / "mavproxy.py"
    if not path.exists():
        pytest.fail(f"MAVProxy is a dev dependency and should be installed at {path}")
    return path


class Listener:
    """pymavlink on MAVProxy's --out port; remembers every vehicle message it has seen."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
        self.seen: list[Any] = []

    def wait(
        self,
        what: str,
        test: Callable[[Any], bool],
        timeout_s: float,
        why: str,
        context: Callable[[], str],
    ) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != 1:
                continue
            self.seen.append(msg)
            if msg.get_type() == what and test(msg):
                return msg
        raise AssertionError(f"no {what} {why} within {timeout_s:g} s\n{context()}")

    def close(self) -> None:
        self.conn.close()


class MavProxyConsole:
    """An unmodified MAVProxy between the vehicle and the listener, driven from its console."""

    def __init__(self, vehicle_port: int, out_port: int, cwd: Path, log: Any) -> None:
        self.proc = subprocess.Popen(
            [
                str(mavproxy()),
                f"--master=udpin:127.0.0.1:{vehicle_port}",
                f"--out=udp:127.0.0.1:{out_port}",
            ],
            stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, text=True, cwd=cwd,
        )  # fmt: skip

    def command(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()  # EOF on the console ends MAVProxy
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            self.proc.wait(timeout=10)


@dataclass
class Session:
    """A SimulatedRover, MAVProxy connected to it, and a listener on MAVProxy's --out."""

    rover: SimulatedRover
    listener: Listener
    console: MavProxyConsole
    mp_log: Path

    def command(self, text: str) -> None:
        self.console.command(text)

    def context(self) -> str:
        """MAVProxy's and the rover's output, for a failed wait's message."""
        return f"\n--- MAVProxy ---\n{self.mp_log.read_text()[-3000:]}\n{self.rover.logs()}"


@contextmanager
def mavproxy_session(
    model: Path,
    tmp_path: Path,
    runtime_args: tuple[str, ...] = (),
    listener_key: bytes | None = None,
) -> Iterator[Session]:
    """The session; on leaving it MAVProxy and the listener are closed and the rover must
    still be alive (``rover.logs()`` stays readable after). ``listener_key``: the listener
    passes only packets validly signed with it."""
    vehicle_port, out_port = free_udp_port(), free_udp_port()
    listener = Listener(out_port)
    if listener_key is not None:
        listener.conn.setup_signing(listener_key, sign_outgoing=False)
    mp_log = tmp_path / "mavproxy.out"
    with (
        SimulatedRover(model, vehicle_port, tmp_path, runtime_args=runtime_args) as rover,
        open(mp_log, "w") as log,
    ):
        console = MavProxyConsole(vehicle_port, out_port, tmp_path, log)
        try:
            yield Session(rover, listener, console, mp_log)
        finally:
            console.close()
            listener.close()
        rover.check_alive()


def test_mavproxy_flies_a_mission(p_controller_onnx: Path, tmp_path: Path) -> None:
    points = [(1.5, 0.0), (3.0, 0.0)]
    mission = tmp_path / "short.waypoints"
    write_wpl(mission, local_mission(points, DEFAULT_ORIGIN))
    with mavproxy_session(p_controller_onnx, tmp_path) as session:
        session.listener.wait(
            "HEARTBEAT", lambda m: True, 60, "forwarded by MAVProxy", session.context
        )
        session.command(f"wp load {mission}")
        session.listener.wait(
            "MISSION_CURRENT",
            lambda m: m.total == 2,
            30,
            "with total 2 after wp load",
            session.context,
        )
        session.command("arm throttle")
        session.listener.wait(
            "HEARTBEAT",
            lambda m: bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
            30,
            "showing the vehicle armed",
            session.context,
        )
        session.command("mode auto")
        session.listener.wait(
            "MISSION_CURRENT",
            lambda m: m.mission_state == mavlink2.MISSION_STATE_COMPLETE,
            120,
            "with mission_state COMPLETE",
            session.context,
        )

    modes = {m.custom_mode for m in session.listener.seen if m.get_type() == "HEARTBEAT"}
    assert RoverMode.AUTO in modes, "MAVProxy's `mode auto` must arrive as Rover mode 10"
    reached = [m.seq for m in session.listener.seen if m.get_type() == "MISSION_ITEM_REACHED"]
    assert sorted(set(reached)) == [0, 1], reached  # row 0 of the file is a waypoint, not home
    assert (tmp_path / "mav.tlog").stat().st_size > 0


def test_mavproxy_signing_setup_turns_signing_on(p_controller_onnx: Path, tmp_path: Path) -> None:
    """`signing setup PASSPHRASE` sends SETUP_SIGNING (key = sha256(passphrase)); the runtime,
    which had no key and was started with --accept-signing-setup (provisioning), takes it,
    saves it mode 0600 and signs from then on; MAVProxy's signed commands still work."""
    import hashlib

    key = hashlib.sha256(b"rover-pass").digest()
    state = tmp_path / "state"
    with mavproxy_session(
        p_controller_onnx,
        tmp_path,
        runtime_args=("--state-dir", str(state), "--accept-signing-setup"),
        listener_key=key,
    ) as session:
        time.sleep(3)  # let MAVProxy see the vehicle (its heartbeats are unsigned so far)
        session.command("signing setup rover-pass")
        session.listener.wait("HEARTBEAT", lambda m: m.get_signed(), 30, "signed", session.context)
        session.command("arm throttle")
        session.listener.wait(
            "HEARTBEAT",
            lambda m: m.get_signed() and bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
            30,
            "signed and armed (MAVProxy's signed command accepted)",
            session.context,
        )
    logs = session.rover.logs()
    saved = state / "signing.key"
    assert saved.read_text().strip() == key.hex()
    assert saved.stat().st_mode & 0o777 == 0o600
    assert key.hex() not in logs and "rover-pass" not in logs
    assert "Signing key set" in logs


def test_mavproxy_signing_setup_is_refused_without_the_option(
    p_controller_onnx: Path, tmp_path: Path
) -> None:
    """Without --accept-signing-setup the runtime refuses MAVProxy's unsigned SETUP_SIGNING:
    it says why, writes no key and keeps sending unsigned. (MAVProxy, which signs from the
    command on, then drops the vehicle's unsigned messages: the checks read the runtime's own
    log and the listener's view up to the command.)"""
    state = tmp_path / "state"
    with mavproxy_session(
        p_controller_onnx, tmp_path, runtime_args=("--state-dir", str(state))
    ) as session:
        session.listener.wait(
            "HEARTBEAT", lambda m: True, 60, "forwarded by MAVProxy", session.context
        )
        session.command("signing setup rover-pass")
        deadline = time.monotonic() + 30
        while "Key setup refused" not in session.rover.logs() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "Key setup refused: no --accept-signing-setup" in session.rover.logs(), (
            session.context()
        )
    logs = session.rover.logs()
    assert not (state / "signing.key").exists()
    assert "Signing key set" not in logs
    assert not any(m.get_header().incompat_flags & 1 for m in session.listener.seen)  # none signed
    assert "1 SETUP_SIGNING refused in all" in logs, logs


def test_mavproxy_rally_load_guided_and_mode_rtl(p_controller_onnx: Path, tmp_path: Path) -> None:
    """`fence load` (mission type FENCE: an inclusion square and an exclusion circle) and
    `rally load` (mission type RALLY), `guided LAT LON ALT` both ways MAVProxy sends it
    (MAV_CMD_DO_REPOSITION by default, MISSION_ITEM_INT current = 2 with
    `guided_use_reposition` off), `rally save` of what the vehicle stores, and `mode rtl` to
    the nearest rally point, ending in HOLD."""
    rally_xy, targets = [(-1.0, 1.5), (8.0, -8.0)], [(2.0, 0.0), (1.0, 2.0)]
    rally = tmp_path / "rally.txt"
    rows = ["QGC WPL 110"]
    for seq, (x, y) in enumerate(rally_xy):  # as MAVProxy's `rally save` writes them
        lat, lon, _ = DEFAULT_ORIGIN.from_enu(x, y)
        rows.append(f"{seq}\t0\t3\t5100\t0.0\t0.0\t0.0\t0.0\t{lat:f}\t{lon:f}\t0.0\t0")
    rally.write_text("\n".join(rows) + "\n")
    fence = tmp_path / "fence.txt"
    rows = ["QGC WPL 110"]
    zones = [(5001, 4.0, x, y) for x, y in ((-9.0, -9.0), (9.0, -9.0), (9.0, 9.0), (-9.0, 9.0))]
    for seq, (command, p1, x, y) in enumerate([*zones, (5004, 1.0, -3.0, -3.0)]):
        lat, lon, _ = DEFAULT_ORIGIN.from_enu(x, y)
        rows.append(f"{seq}\t0\t3\t{command}\t{p1:f}\t0.0\t0.0\t0.0\t{lat:f}\t{lon:f}\t0.0\t0")
    fence.write_text("\n".join(rows) + "\n")
    saved = tmp_path / "saved-rally.txt"
    with mavproxy_session(p_controller_onnx, tmp_path) as session:

        def at(target: tuple[float, float]) -> Callable[[Any], bool]:
            return lambda m: abs(m.y - target[0]) <= 0.6 and abs(m.x - target[1]) <= 0.6

        usable = mavlink2.ESTIMATOR_POS_HORIZ_ABS
        session.listener.wait(
            "ESTIMATOR_STATUS", lambda m: bool(m.flags & usable), 60, "", session.context
        )
        session.command(f"fence load {fence}")
        session.listener.wait(
            "STATUSTEXT", lambda m: m.text == "Fence: 2 zones", 30, "", session.context
        )
        session.command(f"rally load {rally}")
        session.listener.wait(
            "STATUSTEXT", lambda m: m.text == "Rally points: 2", 30, "", session.context
        )
        session.command(f"rally save {saved}")
        session.command("arm throttle")
        session.listener.wait(
            "HEARTBEAT",
            lambda m: bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
            30,
            "showing the vehicle armed",
            session.context,
        )
        session.command("mode guided")
        session.listener.wait(
            "HEARTBEAT", lambda m: m.custom_mode == 15, 30, "in GUIDED", session.context
        )
        for target in targets:
            lat, lon, _ = DEFAULT_ORIGIN.from_enu(*target)
            session.command(f"guided {lat:.7f} {lon:.7f} 0")
            arrived = session.listener.wait(
                "STATUSTEXT",
                lambda m: m.text == "Guided: arrived, holding",
                60,
                "",
                session.context,
            )
            session.listener.wait(
                "LOCAL_POSITION_NED", at(target), 5, f"at {target}", session.context
            )
            session.command("set guided_use_reposition 0")  # the second as MISSION_ITEM_INT
            session.listener.seen.remove(arrived)  # each leg must bring its own
        session.command("mode rtl")
        session.listener.wait(
            "HEARTBEAT", lambda m: m.custom_mode == 4, 60, "in HOLD", session.context
        )
        session.listener.wait(
            "LOCAL_POSITION_NED", at(rally_xy[0]), 10, "at the rally point", session.context
        )
    logs = session.rover.logs()
    texts = [m.text for m in session.listener.seen if m.get_type() == "STATUSTEXT"]
    assert "Guided: arrived, holding" not in texts, texts  # once per leg, no more
    assert "RTL to rally point #0" in texts and "RTL: arrived, HOLD" in texts, texts
    acks = [
        m for m in session.listener.seen if m.get_type() == "MISSION_ACK" and m.mission_type == 0
    ]
    assert [a.type for a in acks] == [mavlink2.MAV_MISSION_ACCEPTED], logs  # the current=2 item
    stored = read_wpl(saved)
    assert [i.command for i in stored] == [mavlink2.MAV_CMD_NAV_RALLY_POINT] * 2
    assert [(i.lat_deg, i.lon_deg) for i in stored] == [
        (round(DEFAULT_ORIGIN.from_enu(x, y)[0], 6), round(DEFAULT_ORIGIN.from_enu(x, y)[1], 6))
        for x, y in rally_xy
    ]
