"""Rendering progress: live bars on a terminal, plain lines everywhere else.

Two renderers behind one small interface, so the CLI never branches on where its output goes.
Pipes, CI logs and the tests get one line per change of state (which scripts can grep);
a terminal gets ``rich`` progress bars, one per waypoint. ``rich`` is optional: the onboard
install has only numpy, onnxruntime and pymavlink, and the plain renderer needs nothing.
"""

from __future__ import annotations

import sys
from typing import Any, Protocol, TextIO

from ground_station.watch import (
    Distance,
    Finished,
    MissionReplaced,
    Note,
    WatchEvent,
    WaypointActive,
    WaypointReached,
)

_DISTANCE_LINE_PERIOD_S = 2.0


def _where(position_m: tuple[float, float] | None) -> str:
    if position_m is None:
        return ""
    return f" at {position_m[0]:.2f} m E, {position_m[1]:.2f} m N"


class Reporter(Protocol):
    def transfer(self, label: str, done: int, total: int) -> None: ...
    def event(self, event: WatchEvent, now: float) -> None: ...
    def close(self) -> None: ...


class PlainReporter:
    """One line per change; distances at most every 2 s so logs stay readable."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self._out = stream or sys.stdout
        self._last_distance_s = -1e9
        self._shown_tenth = -1

    def _line(self, text: str) -> None:
        print(text, file=self._out, flush=True)

    def transfer(self, label: str, done: int, total: int) -> None:
        if total == 0:
            return  # a download before its MISSION_COUNT: nothing to show yet
        tenth = 10 * done // total
        if tenth != self._shown_tenth or done == total:
            self._shown_tenth = tenth
            self._line(f"{label}: {done}/{total} items")

    def event(self, event: WatchEvent, now: float) -> None:
        if isinstance(event, WaypointActive):
            to_go = "" if event.distance_m is None else f": {event.distance_m:.2f} m to go"
            self._line(f"waypoint {event.seq + 1}/{event.total} (seq {event.seq}) active{to_go}")
            self._last_distance_s = now
        elif isinstance(event, Distance):
            if now - self._last_distance_s >= _DISTANCE_LINE_PERIOD_S:
                self._last_distance_s = now
                self._line(f"waypoint seq {event.seq}: {event.distance_m:.2f} m to go")
        elif isinstance(event, WaypointReached):
            self._line(
                f"reached waypoint {event.seq + 1}/{event.total} (seq {event.seq})"
                f"{_where(event.position_m)}"
            )
        elif isinstance(event, MissionReplaced):
            self._line(f"mission replaced on the vehicle ({event.total} items): following it")
        elif isinstance(event, Note):
            self._line(event.text)
        elif isinstance(event, Finished):
            self._line(f"{event.reason}{_where(event.position_m)}")

    def close(self) -> None:
        self._out.flush()


class RichReporter:
    """Live bars on stderr: one for a transfer, one per waypoint (distance covered)."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn

        self._progress: Any = Progress(
            TextColumn("{task.description:<24}"),
            BarColumn(),
            TextColumn("{task.fields[status]}"),
            console=Console(stderr=True),
            transient=False,
        )
        self._started = False
        self._transfers: dict[str, Any] = {}
        self._waypoints: dict[int, Any] = {}

    def _ensure_started(self) -> None:
        if not self._started:  # only commands that show progress take over the terminal
            self._started = True
            self._progress.start()

    def _print(self, text: str) -> None:
        self._progress.console.print(text, highlight=False)

    def transfer(self, label: str, done: int, total: int) -> None:
        if total == 0:
            return
        self._ensure_started()
        task = self._transfers.get(label)
        if task is None:
            task = self._progress.add_task(label, total=max(total, 1), status="")
            self._transfers[label] = task
        self._progress.update(
            task, total=max(total, 1), completed=done, status=f"{done}/{total} items"
        )

    def event(self, event: WatchEvent, now: float) -> None:
        self._ensure_started()
        if isinstance(event, WaypointActive):
            start = event.distance_m if event.distance_m is not None else 1.0
            task = self._waypoints.get(event.seq)
            if task is None:
                label = f"waypoint {event.seq + 1}/{event.total}"
                task = self._progress.add_task(label, total=max(start, 0.01), status="")
                self._waypoints[event.seq] = task
            self._progress.update(task, total=max(start, 0.01), completed=0)
        elif isinstance(event, Distance):
            task = self._waypoints.get(event.seq)
            if task is not None:
                total = self._progress.tasks[task].total or 0.01
                if event.distance_m > total:
                    total = event.distance_m
                self._progress.update(
                    task,
                    total=total,
                    completed=total - event.distance_m,
                    status=f"{event.distance_m:6.2f} m to go",
                )
        elif isinstance(event, WaypointReached):
            task = self._waypoints.get(event.seq)
            if task is not None:
                total = self._progress.tasks[task].total
                self._progress.update(task, completed=total, status="reached")
            self._print(f"reached waypoint {event.seq + 1}/{event.total}{_where(event.position_m)}")
        elif isinstance(event, MissionReplaced):
            for task in self._waypoints.values():
                self._progress.remove_task(task)
            self._waypoints.clear()
            self._print(f"mission replaced on the vehicle ({event.total} items): following it")
        elif isinstance(event, Note):
            self._print(event.text)
        elif isinstance(event, Finished):
            self._print(f"{event.reason}{_where(event.position_m)}")

    def close(self) -> None:
        if self._started:
            self._started = False
            self._progress.stop()


def make_reporter(plain: bool = False) -> Reporter:
    """Bars when stderr is a terminal and ``rich`` is installed, else plain lines."""
    if not plain and sys.stderr.isatty():
        try:
            return RichReporter()
        except ImportError:
            pass
    return PlainReporter()
