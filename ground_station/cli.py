"""``ppmc-gcs``: a command-line ground station for the PPMC rover runtime (or any MAVLink rover).

Each subcommand connects, waits for the vehicle's HEARTBEAT, does one job and exits, so it can
be scripted (``upload``, ``arm``, ``mode AUTO``, ``watch``) and its exit status trusted:
0 done, 1 the vehicle refused or the mission failed, 2 bad arguments or mission file (nothing
was sent), 3 no vehicle / no answer / ``watch --timeout``. Errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ground_station.link import (
    EXIT_FAILED,
    EXIT_TIMEOUT,
    EXIT_USAGE,
    GcsError,
    VehicleLink,
    result_name,
)
from ground_station.logs import LogClientSettings, LogDownload, LogEntry, LogList
from ground_station.missions import (
    ITEM_LISTS,
    format_table,
    goto_target,
    list_items,
    local_mission,
    parse_local_points,
)
from ground_station.settings import DEFAULT_CONNECT, GcsSettings
from ground_station.ui import Reporter, make_reporter
from ground_station.watch import MissionReplaced, MissionWatcher
from protocols.geo import DEFAULT_ORIGIN, GeoOrigin, parse_home
from protocols.mavlink import (
    ARM_FORCE_MAGIC,
    RoverMode,
    SigningKeyError,
    mavlink2,
    read_signing_key,
)
from protocols.mission import (
    GroundMissionClient,
    MissionClientSettings,
    MissionItem,
    TransferResult,
)
from protocols.wpl import read_wpl, write_wpl

_SEQ0_RULE = """\
seq 0: this vehicle treats seq 0 as the first waypoint (the PX4 rule), not as home; its home
is fixed (--home). `upload FILE` sends the file's rows exactly as written, as MAVProxy's
`wp load` does. Files saved by MAVProxy from ArduPilot or by Mission Planner carry home in
row 0: pass --skip-home, or the rover drives to home first."""

_EPILOG = f"""\
examples (one machine, runtime started with its default --gcs udpout:127.0.0.1:14550):
  ppmc-gcs upload configs/missions/case4.waypoints
  ppmc-gcs upload --local "2,0 2,2"        # metres east,north of home
  ppmc-gcs arm && ppmc-gcs mode AUTO && ppmc-gcs watch --timeout 300
  ppmc-gcs download mission.waypoints
  ppmc-gcs goto 3,-2 && ppmc-gcs arm         # GUIDED: drive 3 m east, 2 m south of home
  ppmc-gcs rally upload rally.txt && ppmc-gcs mode RTL
  ppmc-gcs fence upload fence.txt           # inclusion/exclusion zones, a return point
  ppmc-gcs --connect udpin:0.0.0.0:14551 --tlog flight.tlog watch
  ppmc-gcs logs list && ppmc-gcs logs get 3 run3.tlog   # the onboard log of the 3rd arming

exit status: 0 done; 1 refused by the vehicle or mission failed; 2 bad arguments or mission
file (nothing sent); 3 no vehicle heard, no answer after all retries, or watch timed out.

{_SEQ0_RULE}
"""


def _positive_s(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def _home(text: str) -> GeoOrigin:
    try:
        return parse_home(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--home ")) from None


def _add_home(parser: argparse.ArgumentParser, default: Any) -> None:
    parser.add_argument(
        "--home",
        type=_home,
        default=default,
        metavar="LAT,LON[,ALT]",
        help="lat/lon of the vehicle's local origin, for --local metres and the local "
        f"coordinates shown (default {DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg}: "
        "the runtime's default home)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ppmc-gcs",
        description="Command-line ground station: upload/download missions, arm, set the "
        "mode and follow a mission over MAVLink 2.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g = parser.add_argument_group("connection (give these before the subcommand)")
    g.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        metavar="URL",
        help=f"pymavlink URL of the vehicle link (default {DEFAULT_CONNECT}, where "
        "ppmc-runtime's default --gcs sends); udpout:HOST:PORT and tcp:HOST:PORT also work",
    )
    g.add_argument(
        "--tlog",
        type=Path,
        metavar="FILE",
        help="record all traffic, both directions, as a MAVLink telemetry log (MAVProxy's "
        ".tlog: 8-byte big-endian microsecond timestamp + raw packet)",
    )
    g.add_argument(
        "--timeout",
        dest="heartbeat_timeout_s",
        type=_positive_s,
        default=10.0,
        metavar="S",
        help="seconds to wait for the vehicle's first HEARTBEAT (default 10)",
    )
    g.add_argument(
        "--reply-timeout",
        dest="reply_timeout_s",
        type=_positive_s,
        default=1.5,
        metavar="S",
        help="seconds before an unanswered command or mission message is resent (default 1.5)",
    )
    g.add_argument(
        "--retries",
        type=int,
        default=5,
        metavar="N",
        help="resends of an unanswered message before giving up (default 5)",
    )
    g.add_argument(
        "--sysid",
        type=int,
        default=255,
        metavar="ID",
        help="this ground station's MAVLink system id (default 255)",
    )
    g.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="sign with the MAVLink 2 key in FILE (64 hex digits, or a passphrase as for "
        "MAVProxy's `signing setup`; must not be readable by group/others) and accept only "
        "validly signed messages (default: unsigned)",
    )
    _add_home(parser, DEFAULT_ORIGIN)
    parser.add_argument(
        "--plain",
        action="store_true",
        help="plain line output even on a terminal (no live progress bars)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser(
        "upload",
        help="upload a mission (QGC WPL 110 file or --local points)",
        description="Upload a mission; the stored mission changes only if the vehicle "
        "accepts all of it.",
        epilog=_SEQ0_RULE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = up.add_mutually_exclusive_group(required=True)
    src.add_argument("file", nargs="?", type=Path, help="QGC WPL 110 file (MAVProxy wp save)")
    src.add_argument(
        "--local",
        metavar='"E,N E,N ..."',
        help='waypoints in metres east,north of home, e.g. "12,7 -12,7"; write '
        "--local=-3,2 when a single point starts with a minus sign",
    )
    up.add_argument(
        "--radius",
        type=float,
        default=0.0,
        metavar="M",
        help="--local only: acceptance radius (param2); 0 = the vehicle's default",
    )
    up.add_argument(
        "--hold",
        type=float,
        default=0.0,
        metavar="S",
        help="--local only: hold time (param1; default 0)",
    )
    up.add_argument(
        "--skip-home",
        action="store_true",
        help="drop the file's row 0 (the home row MAVProxy/Mission Planner files carry)",
    )
    _add_home(up, argparse.SUPPRESS)

    down = sub.add_parser(
        "download",
        help="print the vehicle's mission, or save it as QGC WPL 110",
        description="Download the stored mission: a table on stdout, or a WPL file.",
    )
    down.add_argument("file", nargs="?", type=Path, help="write the mission here (WPL 110)")
    _add_home(down, argparse.SUPPRESS)

    sub.add_parser("clear", help="delete the vehicle's mission", description="MISSION_CLEAR_ALL.")
    for name, verb in (("arm", "arm"), ("disarm", "disarm")):
        p = sub.add_parser(
            name,
            help=f"{verb} the vehicle",
            description=f"MAV_CMD_COMPONENT_ARM_DISARM: {verb}, retried until acknowledged.",
        )
        p.add_argument("--force", action="store_true", help="skip the vehicle's checks")

    modes = ", ".join(m.name for m in RoverMode)
    mode = sub.add_parser(
        "mode",
        help="set the flight mode (MANUAL, HOLD, AUTO, ...)",
        description=f"Set the mode with MAV_CMD_DO_SET_MODE, ArduPilot Rover numbers: {modes} "
        "(or a number). Falls back to SET_MODE if the command is unsupported.",
    )
    mode.add_argument("name", metavar="NAME", help=f"one of {modes}, or a custom-mode number")

    start = sub.add_parser(
        "start", help="start the mission (MAV_CMD_MISSION_START)", description="Start the mission."
    )
    start.add_argument("--first", type=int, default=0, help="first item (default 0)")
    start.add_argument("--last", type=int, default=0, help="last item (default 0: to the end)")

    goto = sub.add_parser(
        "goto",
        help="drive to a point in GUIDED (MAV_CMD_DO_REPOSITION)",
        description="Set the GUIDED target with MAV_CMD_DO_REPOSITION (COMMAND_INT, degE7, "
        "change-mode flag set): the vehicle enters GUIDED and, once armed, drives there and "
        "stops. A new goto replaces the target at once. Refused (exit 1) when the point is "
        "outside the vehicle's fence or its estimate cannot drive.",
    )
    goto.add_argument(
        "point",
        nargs="?",
        metavar="E,N",
        help="metres east,north of --home; one starting with a minus sign goes after --, "
        "e.g. `goto -- -3,2`",
    )
    goto.add_argument("--latlon", metavar="LAT,LON", help="the target in decimal degrees instead")
    _add_home(goto, argparse.SUPPRESS)

    lists = {
        "rally": (
            "rally points, where RTL goes: upload FILE | download [FILE] | clear",
            "The vehicle's rally points (mission type RALLY): RTL drives to the nearest one, "
            "or home without any. Files are QGC WPL 110 with NAV_RALLY_POINT rows, as "
            "MAVProxy's `rally save` writes them.",
            "RTL then goes home",
        ),
        "fence": (
            "the geofence's zones: upload FILE | download [FILE] | clear",
            "The vehicle's uploaded fence (mission type FENCE): inclusion and exclusion "
            "polygons (NAV_FENCE_POLYGON_VERTEX_*, param1 the vertex count on every vertex), "
            "circles (NAV_FENCE_CIRCLE_*, param1 the radius) and a return point, enforced with "
            "its map and radius fence (FENCE_ENABLE, FENCE_ACTION). Files are QGC WPL 110, as "
            "MAVProxy's `fence save` writes them.",
            "the map and radius fence stay",
        ),
    }
    for kind, (summary, description, after_clear) in lists.items():
        label = ITEM_LISTS[kind][2]
        kind_parser = sub.add_parser(kind, help=summary, description=description)
        actions = kind_parser.add_subparsers(dest="list_command", required=True, metavar="ACTION")
        up_list = actions.add_parser("upload", help=f"replace the {label} with FILE's")
        up_list.add_argument("file", type=Path, help="QGC WPL 110 file")
        down_list = actions.add_parser("download", help=f"print the {label}, or save them")
        down_list.add_argument("file", nargs="?", type=Path, help="write them here (WPL 110)")
        _add_home(down_list, argparse.SUPPRESS)
        actions.add_parser("clear", help=f"delete the {label} ({after_clear})")

    logs = sub.add_parser(
        "logs",
        help="the vehicle's onboard logs: list | get N [FILE] | erase",
        description="The onboard logs (one MAVLink telemetry log per arming) over LOG_REQUEST_LIST "
        "/ LOG_REQUEST_DATA / LOG_ERASE. `get` writes a .tlog that mavlogdump.py and "
        "MAVExplorer read, and says how many messages it holds.",
    )
    log_actions = logs.add_subparsers(dest="logs_command", required=True, metavar="ACTION")
    log_actions.add_parser("list", help="id, size and start time of every log")
    get = log_actions.add_parser("get", help="download log N")
    get.add_argument("log_id", type=int, metavar="N", help="the log's id (see `logs list`)")
    get.add_argument(
        "file", nargs="?", type=Path, default=None, help="write it here (default: log_N.tlog)"
    )
    log_actions.add_parser("erase", help="delete every log (refused while armed)")

    watch = sub.add_parser(
        "watch",
        help="follow the mission live until it completes or fails",
        description="Follow the mission: distance to the current waypoint and each reach. "
        "Exits 0 when the mission completes (MISSION_CURRENT COMPLETE, or the last "
        "MISSION_ITEM_REACHED), 1 on a failsafe (STATUSTEXT ERROR or worse), a disarm "
        "mid-mission or a lost link, 3 on --timeout.",
    )
    watch.add_argument(
        "--timeout",
        dest="watch_timeout_s",
        type=_positive_s,
        default=None,
        metavar="S",
        help="give up after S seconds (default: no limit)",
    )
    _add_home(watch, argparse.SUPPRESS)
    return parser


# --- subcommands -----------------------------------------------------------------------------


def _client(
    link: VehicleLink, mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION
) -> GroundMissionClient:
    s, v = link.settings, link.vehicle
    assert v is not None
    return GroundMissionClient(
        MissionClientSettings(
            system_id=s.system_id,
            component_id=s.component_id,
            target_system=v.system_id,
            target_component=v.component_id,
            timeout_s=s.reply_timeout_s,
            max_retries=s.retries,
            mission_type=mission_type,
        )
    )


def _transfer_failed(result: TransferResult, link: VehicleLink) -> GcsError:
    if result.error == "timeout":
        s = link.settings
        return GcsError(
            f"{result.operation} timed out: no answer after {s.retries + 1} tries "
            f"({s.reply_timeout_s:g} s each)",
            EXIT_TIMEOUT,
        )
    verb = {"upload": "upload rejected", "download": "download failed", "clear": "clear rejected"}
    return GcsError(f"{verb[result.operation]} by the vehicle: {result.error}", EXIT_FAILED)


def _download(
    link: VehicleLink,
    reporter: Reporter,
    on_message: Any = None,
    mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION,
) -> list[MissionItem]:
    client = _client(link, mission_type)
    result = link.run_transfer(
        client,
        client.start_download(time.monotonic()),
        lambda done, total: reporter.transfer("download", done, total),
        on_message,
    )
    if not result.ok:
        raise _transfer_failed(result, link)
    return list(result.items)


def _mission_to_upload(args: argparse.Namespace) -> list[MissionItem]:
    """The items to send, checked before any socket opens (bad input sends nothing)."""
    if args.local is not None:
        try:
            points = parse_local_points(args.local)
            return local_mission(
                points, args.home, acceptance_radius_m=args.radius, hold_s=args.hold
            )
        except ValueError as error:
            raise GcsError(str(error), EXIT_USAGE) from None
    try:
        items = read_wpl(args.file)
    except OSError as error:
        raise GcsError(f"cannot read {args.file}: {error.strerror or error}", EXIT_USAGE) from None
    except (ValueError, UnicodeDecodeError) as error:
        raise GcsError(str(error), EXIT_USAGE) from None
    if args.skip_home:
        items = items[1:]
        if items and not any(it.current for it in items):
            items[0] = replace(items[0], current=1)
    if not items:
        raise GcsError(
            f"{args.file}: no mission items (use `ppmc-gcs clear` to empty the mission)",
            EXIT_USAGE,
        )
    return items


def _list_to_upload(path: Path, kind: str) -> list[MissionItem]:
    """The rally points or fence items of a WPL file, checked before any socket opens."""
    try:
        return list_items(read_wpl(path), str(path), kind)
    except OSError as error:
        raise GcsError(f"cannot read {path}: {error.strerror or error}", EXIT_USAGE) from None
    except (ValueError, UnicodeDecodeError) as error:
        raise GcsError(str(error), EXIT_USAGE) from None


def cmd_upload(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    items = args.items
    link.connect()
    client = _client(link)
    result = link.run_transfer(
        client,
        client.start_upload(items, time.monotonic()),
        lambda done, total: reporter.transfer("upload", done, total),
    )
    reporter.close()
    if not result.ok:
        raise _transfer_failed(result, link)
    print(f"uploaded {len(items)} items")
    return 0


def cmd_download(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    link.connect()
    items = _download(link, reporter)
    reporter.close()
    if args.file is None:
        print(format_table(items, args.home))
    else:
        try:
            write_wpl(args.file, items)
        except OSError as error:
            raise GcsError(f"cannot write {args.file}: {error.strerror}", EXIT_USAGE) from None
        print(f"downloaded {len(items)} items to {args.file}")
    return 0


def cmd_clear(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    link.connect()
    client = _client(link)
    result = link.run_transfer(client, client.start_clear(time.monotonic()))
    if not result.ok:
        raise _transfer_failed(result, link)
    print("mission cleared")
    return 0


def _expect_accepted(result: int, what: str) -> None:
    if result != mavlink2.MAV_RESULT_ACCEPTED:
        raise GcsError(f"{what} rejected by the vehicle: {result_name(result)}", EXIT_FAILED)


def cmd_arm(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    arm = args.command == "arm"
    link.connect()
    force = ARM_FORCE_MAGIC if args.force else 0
    result = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, force)
    _expect_accepted(result, args.command)
    print("armed" if arm else "disarmed")
    return 0


def parse_mode(name: str) -> int:
    """A Rover mode name (any case) or a custom-mode number."""
    if name.isdigit():
        return int(name)
    try:
        return int(RoverMode[name.upper()])
    except KeyError:
        modes = ", ".join(m.name for m in RoverMode)
        raise GcsError(f"unknown mode {name!r}: choose one of {modes}", EXIT_USAGE) from None


def _wait_for_mode(link: VehicleLink, mode: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while (remaining := deadline - time.monotonic()) > 0:
        msg = link.recv(remaining)
        if (
            msg is not None
            and msg.get_type() == "HEARTBEAT"
            and link.from_vehicle(msg)
            and msg.custom_mode == mode
        ):
            return True
    return False


def cmd_mode(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    mode = args.mode_number
    link.connect()
    label = args.name.upper()
    result = link.command(
        mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
    )
    if result == mavlink2.MAV_RESULT_UNSUPPORTED:
        # Older vehicles only know the SET_MODE message, which gets no ack: the heartbeat tells.
        v = link.vehicle
        assert v is not None
        link.send(
            [
                mavlink2.MAVLink_set_mode_message(
                    v.system_id, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
                )
            ]
        )
        if not _wait_for_mode(link, mode, 3.0):
            _expect_accepted(result, f"mode {label}")
    else:
        _expect_accepted(result, f"mode {label}")
    print(f"mode {label}")
    return 0


def cmd_start(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    link.connect()
    result = link.command(mavlink2.MAV_CMD_MISSION_START, args.first, args.last)
    _expect_accepted(result, "mission start")
    print("mission started")
    return 0


def cmd_goto(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    lat, lon = args.target_deg
    link.connect()
    result = link.command_int(
        mavlink2.MAV_CMD_DO_REPOSITION,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        (-1.0, mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),  # default speed; enter GUIDED
        round(lat * 1e7),
        round(lon * 1e7),
        0.0,
    )
    _expect_accepted(result, "goto")
    east, north, _ = args.home.to_enu(lat, lon, args.home.alt_m)
    print(f"GUIDED to {lat:.7f},{lon:.7f} ({east:.2f} m east, {north:.2f} m north of home)")
    return 0


def cmd_list(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    """``rally`` and ``fence``: the mission protocol on their mission type."""
    kind, action = args.command, args.list_command
    mission_type, _, label = ITEM_LISTS[kind]
    link.connect()
    if action == "download":
        items = _download(link, reporter, mission_type=mission_type)
        reporter.close()
        if args.file is None:
            print(format_table(items, args.home) if items else f"(no {label})")
            return 0
        try:
            write_wpl(args.file, items)
        except OSError as error:
            raise GcsError(f"cannot write {args.file}: {error.strerror}", EXIT_USAGE) from None
        print(f"downloaded {len(items)} {label} to {args.file}")
        return 0
    client = _client(link, mission_type)
    now = time.monotonic()
    if action == "upload":
        first = client.start_upload(args.items, now)
        result = link.run_transfer(
            client, first, lambda done, total: reporter.transfer(kind, done, total)
        )
    else:
        result = link.run_transfer(client, client.start_clear(now))
    reporter.close()
    if not result.ok:
        raise _transfer_failed(result, link)
    print(f"uploaded {len(args.items)} {label}" if action == "upload" else f"{kind} cleared")
    return 0


def cmd_watch(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    started = time.monotonic()
    limit_s: float | None = args.watch_timeout_s
    link.connect()
    items = _download(link, reporter)
    if not items:
        raise GcsError("the vehicle has no mission: upload one first", EXIT_FAILED)
    watcher = MissionWatcher(items, args.home, time.monotonic())

    def feed(msg: Any) -> None:
        if link.from_vehicle(msg):
            for event in watcher.handle(msg, time.monotonic()):
                reporter.event(event, time.monotonic())

    try:
        while watcher.result is None:
            now = time.monotonic()
            if limit_s is not None and now - started > limit_s:
                where = (
                    "before the mission started"
                    if watcher.active_seq is None
                    else f"heading for waypoint {watcher.active_seq + 1}/{watcher.total}"
                )
                raise GcsError(f"watch timed out after {limit_s:g} s, {where}", EXIT_TIMEOUT)
            msg = link.recv(0.1)
            events = watcher.handle(msg, now) if msg is not None and link.from_vehicle(msg) else []
            events += watcher.poll(time.monotonic())
            for event in events:
                reporter.event(event, time.monotonic())
                if isinstance(event, MissionReplaced) and watcher.result is None:
                    watcher.set_mission(_download(link, reporter, feed))
    finally:
        reporter.close()
    assert watcher.result is not None
    return 0 if watcher.result.ok else EXIT_FAILED


def _log_settings(link: VehicleLink) -> LogClientSettings:
    v = link.vehicle
    assert v is not None
    s = link.settings
    return LogClientSettings(v.system_id, v.component_id, s.reply_timeout_s, s.retries)


def _pump(link: VehicleLink, client: LogList | LogDownload, first: list[Any]) -> list[Any]:
    """Run a log client until it is done; returns the vehicle's STATUSTEXTs meanwhile."""
    texts: list[Any] = []
    link.send(first)
    while not client.done:
        msg = link.recv(0.05)
        if msg is not None and link.from_vehicle(msg):
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg)
            link.send(client.handle(msg, time.monotonic()))
        link.send(client.poll(time.monotonic()))
    return texts


def _list_logs(link: VehicleLink) -> dict[int, LogEntry]:
    listing = LogList(_log_settings(link))
    _pump(link, listing, listing.start(time.monotonic()))
    if listing.failed:
        raise GcsError("no LOG_ENTRY answer from the vehicle", EXIT_TIMEOUT)
    return listing.entries


def cmd_logs(link: VehicleLink, args: argparse.Namespace, reporter: Reporter) -> int:
    link.connect()
    entries = _list_logs(link)
    if args.logs_command == "list":
        if not entries:
            print("(no logs)")
        for e in sorted(entries.values(), key=lambda e: e.log_id):
            start = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(e.time_utc_s))
            print(f"{e.log_id:5d}  {e.size_bytes:10d} bytes  {start} UTC")
        return 0
    if args.logs_command == "erase":
        for _ in range(link.settings.retries + 1):
            link.send([mavlink2.MAVLink_log_erase_message(*_target(link))])
            remaining = _list_logs(link)
            if not remaining or (link.last_heartbeat is not None and _armed(link)):
                break
        if remaining:
            why = "the vehicle is armed" if _armed(link) else "logs remain"
            raise GcsError(f"erase refused: {why} ({len(remaining)} logs)", EXIT_FAILED)
        print(f"erased {len(entries)} logs")
        return 0
    entry = entries.get(args.log_id)
    if entry is None:
        have = ", ".join(str(i) for i in sorted(entries)) or "none"
        raise GcsError(f"no log {args.log_id} on the vehicle (it has: {have})", EXIT_FAILED)
    path = args.file or Path(f"log_{args.log_id}.tlog")
    download = LogDownload(_log_settings(link), entry.log_id, entry.size_bytes)
    started = time.monotonic()
    _pump(link, download, download.start(started))
    link.send([download.end()])
    if download.failed:
        raise GcsError(
            f"log {args.log_id}: {download.received} of {entry.size_bytes} bytes before the "
            "vehicle stopped answering",
            EXIT_TIMEOUT,
        )
    try:
        path.write_bytes(download.data())
    except OSError as error:
        raise GcsError(f"cannot write {path}: {error.strerror}", EXIT_USAGE) from None
    elapsed = time.monotonic() - started
    print(
        f"log {args.log_id}: {entry.size_bytes} bytes in {elapsed:.1f} s "
        f"({download.requests} requests) to {path}, {_count_messages(path)} messages"
    )
    return 0


def _target(link: VehicleLink) -> tuple[int, int]:
    v = link.vehicle
    assert v is not None
    return v.system_id, v.component_id


def _armed(link: VehicleLink) -> bool:
    hb = link.last_heartbeat
    return hb is not None and bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


def _count_messages(path: Path) -> int:
    """How many MAVLink messages pymavlink reads from a downloaded .tlog."""
    from pymavlink import mavutil

    log = mavutil.mavlogfile(str(path))  # by content, whatever the name ends in
    count = 0
    try:
        while log.recv_match(blocking=False) is not None:
            count += 1
    finally:
        log.close()
    return count


_COMMANDS = {
    "upload": cmd_upload,
    "download": cmd_download,
    "clear": cmd_clear,
    "arm": cmd_arm,
    "disarm": cmd_arm,
    "mode": cmd_mode,
    "start": cmd_start,
    "goto": cmd_goto,
    "rally": cmd_list,
    "fence": cmd_list,
    "watch": cmd_watch,
    "logs": cmd_logs,
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        key = None if args.signing_key is None else read_signing_key(args.signing_key)
    except SigningKeyError as error:
        print(f"ppmc-gcs: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    try:
        settings = GcsSettings(
            signing_key=key,
            connect=args.connect,
            heartbeat_timeout_s=args.heartbeat_timeout_s,
            reply_timeout_s=args.reply_timeout_s,
            retries=args.retries,
            system_id=args.sysid,
            tlog=args.tlog,
            home=args.home,
        )
    except ValueError as error:
        parser.error(str(error))
    try:
        # Everything the user typed is checked before a socket opens.
        if args.command == "upload":
            args.items = _mission_to_upload(args)
        elif args.command == "mode":
            args.mode_number = parse_mode(args.name)
        elif args.command == "goto":
            try:
                args.target_deg = goto_target(args.point, args.latlon, args.home)
            except ValueError as error:
                raise GcsError(str(error), EXIT_USAGE) from None
        elif args.command in ITEM_LISTS and args.list_command == "upload":
            args.items = _list_to_upload(args.file, args.command)
        reporter = make_reporter(args.plain)
        try:
            with VehicleLink(settings) as link:
                return _COMMANDS[args.command](link, args, reporter)
        finally:
            reporter.close()
    except GcsError as error:
        print(f"ppmc-gcs: error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        print("ppmc-gcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
