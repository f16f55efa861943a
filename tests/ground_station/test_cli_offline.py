"""`ppmc-gcs` failures a user can cause without any vehicle: every one is a clear one-line
error and a non-zero exit, and bad input is refused before a socket opens."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from ground_station.cli import _mission_to_upload, build_parser, main, parse_mode
from ground_station.link import EXIT_TIMEOUT, EXIT_USAGE, GcsError
from protocols.mavlink import RoverMode
from sim_vehicle.stack import free_udp_port
from tests.ground_station.helpers import gcs_command, run_gcs

GOOD_ROW = "0\t1\t3\t16\t0\t0\t0\t0\t35.29\t-111.45\t0\t1"


def test_no_vehicle_is_a_clear_error_within_the_timeout() -> None:
    port = free_udp_port()
    started = time.monotonic()
    done = run_gcs(port, "--timeout", "1", "arm", timeout_s=30)
    elapsed = time.monotonic() - started
    assert done.returncode == EXIT_TIMEOUT
    assert done.stderr.strip() == (
        f"ppmc-gcs: error: no vehicle heard on udpin:127.0.0.1:{port} within 1 s "
        "(is ppmc-runtime running with --gcs pointing here?)"
    )
    assert elapsed < 10  # 1 s wait plus interpreter start-up, not a hang


def test_malformed_file_names_the_line_and_sends_nothing(tmp_path: Path) -> None:
    """No --timeout wait happens: the file is refused before the link opens."""
    bad = tmp_path / "bad.waypoints"
    bad.write_text(f"QGC WPL 110\n{GOOD_ROW}\n# comment\n1\t0\t3\t16\t0\t0\t0\n")
    started = time.monotonic()
    done = run_gcs(free_udp_port(), "--timeout", "30", "upload", str(bad))
    assert time.monotonic() - started < 15
    assert done.returncode == EXIT_USAGE
    assert done.stderr.startswith(f"ppmc-gcs: error: {bad} line 4: expected 12 fields")
    assert len(done.stderr.strip().splitlines()) == 1
    assert "upload" not in done.stdout


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("QGC WPL 100\n", "line 1: expected 'QGC WPL 110'"),
        (f"QGC WPL 110\n{GOOD_ROW.replace('35.29', '95.0')}\n", "line 2: lat/lon out of range"),
        ("QGC WPL 110\n", "no mission items"),
    ],
)
def test_other_bad_files(tmp_path: Path, content: str, fragment: str) -> None:
    path = tmp_path / "m.waypoints"
    path.write_text(content)
    done = run_gcs(free_udp_port(), "--timeout", "30", "upload", str(path))
    assert done.returncode == EXIT_USAGE and fragment in done.stderr


def test_missing_file_and_bad_local_points(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = f"udpin:127.0.0.1:{free_udp_port()}"
    assert main(["--connect", port, "upload", str(tmp_path / "none.waypoints")]) == EXIT_USAGE
    assert "cannot read" in capsys.readouterr().err
    assert main(["--connect", port, "upload", "--local", "1,2 3"]) == EXIT_USAGE
    assert "--local point 2 '3'" in capsys.readouterr().err
    assert main(["--connect", port, "mode", "FLY"]) == EXIT_USAGE
    assert "unknown mode 'FLY'" in capsys.readouterr().err


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (
        ["--retries", "-1", "clear"],
        ["--sysid", "0", "clear"],
        ["--timeout", "0", "clear"],
        ["--home", "95,0", "clear"],
        ["upload"],
        ["upload", "f.waypoints", "--local", "1,2"],
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2, argv
        assert ": error:" in capsys.readouterr().err


def test_global_and_watch_timeouts_are_separate() -> None:
    args = build_parser().parse_args(["--timeout", "4", "watch", "--timeout", "120"])
    assert (args.heartbeat_timeout_s, args.watch_timeout_s) == (4.0, 120.0)
    args = build_parser().parse_args(["upload", "--local", "1,2", "--home", "10,20"])
    assert (args.home.lat_deg, args.home.lon_deg) == (10.0, 20.0)
    args = build_parser().parse_args(["--home", "10,20", "download"])
    assert args.home.lat_deg == 10.0


def test_mode_names() -> None:
    assert parse_mode("auto") == int(RoverMode.AUTO) == 10
    assert parse_mode("HOLD") == 4 and parse_mode("15") == 15
    with pytest.raises(GcsError):
        parse_mode("-1")


def test_help_documents_the_seq0_rule() -> None:
    import subprocess

    top = subprocess.run([*gcs_command(), "--help"], capture_output=True, text=True, check=True)
    for word in ("upload", "download", "clear", "arm", "disarm", "mode", "start", "watch"):
        assert word in top.stdout
    assert "exit status" in top.stdout and "udpin:0.0.0.0:14550" in top.stdout
    up = subprocess.run(
        [*gcs_command(), "upload", "--help"], capture_output=True, text=True, check=True
    )
    assert "seq 0" in up.stdout and "--skip-home" in up.stdout


def test_negative_local_points_parse() -> None:
    parser = build_parser()
    assert parser.parse_args(["upload", "--local", "-12,7 12,7"]).local == "-12,7 12,7"
    assert parser.parse_args(["upload", "--local=-12,7"]).local == "-12,7"


def test_files_are_sent_as_written_unless_skip_home(tmp_path: Path) -> None:
    """Row 0 is a waypoint (seq-0 rule); --skip-home drops a Mission Planner home row."""
    path = tmp_path / "mp.waypoints"
    home = "0\t1\t0\t16\t0\t0\t0\t0\t35.29\t-111.45\t2100\t1"
    wp = "1\t0\t3\t16\t0\t0\t0\t0\t35.2901\t-111.45\t0\t1"
    path.write_text(f"QGC WPL 110\n{home}\n{wp}\n")
    as_is = _mission_to_upload(build_parser().parse_args(["upload", str(path)]))
    assert [(it.frame, it.current) for it in as_is] == [(0, 1), (3, 0)]
    skipped = _mission_to_upload(build_parser().parse_args(["upload", str(path), "--skip-home"]))
    assert [(it.frame, it.current, it.x) for it in skipped] == [(3, 1, 352901000)]


RALLY_ROW = "0\t0\t3\t5100\t0\t0\t0\t0\t35.29\t-111.45\t0\t0"
LOCAL_RALLY_ROW = "0\t0\t1\t5100\t0\t0\t0\t0\t3.0\t4.0\t0\t0"


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["goto"], "goto needs EAST,NORTH metres or --latlon LAT,LON"),
        (["goto", "3"], "goto '3': expected two numbers"),
        (["goto", "3,x"], "goto '3,x': not a number"),
        (["goto", "nan,1"], "coordinates must be finite"),
        (["goto", "--latlon", "91,0"], "latitude within +-90"),
        (["goto", "--latlon", "35,1", "2,2"], "not both"),
        (["rally", "upload", "missing.txt"], "cannot read missing.txt"),
    ],
)
def test_bad_goto_and_rally_arguments_send_nothing(
    argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Refused before a socket opens: ``--timeout 30`` would otherwise wait for a vehicle."""
    started = time.monotonic()
    code = main(["--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "30", *argv])
    assert code == EXIT_USAGE and time.monotonic() - started < 5
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("QGC WPL 110\n", "no rally points"),
        (f"QGC WPL 110\n{GOOD_ROW}\n", "row 0 is NAV_WAYPOINT in frame 3, not NAV_RALLY_POINT"),
        (f"QGC WPL 110\n{LOCAL_RALLY_ROW}\n", "NAV_RALLY_POINT in frame 1"),
    ],
)
def test_bad_rally_files_send_nothing(
    tmp_path: Path, content: str, fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rally.txt"
    path.write_text(content)
    code = main(["--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "30",
                 "rally", "upload", str(path)])  # fmt: skip
    assert code == EXIT_USAGE and fragment in capsys.readouterr().err


def test_a_fence_file_of_other_rows_sends_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "fence.txt"
    path.write_text(f"QGC WPL 110\n{RALLY_ROW}\n")
    code = main(["--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "30",
                 "fence", "upload", str(path)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == EXIT_USAGE and "row 0 is NAV_RALLY_POINT in frame 3, not NAV_FENCE_" in err
