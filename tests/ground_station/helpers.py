"""Running the real `ppmc-gcs` console script against real processes on free UDP ports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from sim_vehicle.stack import child_env as _env

BIN = Path(sys.executable).parent


def gcs_command() -> list[str]:
    script = BIN / "ppmc-gcs"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "ground_station.cli"]  # an un-installed checkout


def run_gcs(
    port: int, *args: str, timeout_s: float = 60.0, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """`ppmc-gcs --connect udpin:127.0.0.1:PORT ARGS...`, output captured as text."""
    return subprocess.run(
        [*gcs_command(), "--connect", f"udpin:127.0.0.1:{port}", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=cwd,
        env=_env(),
        check=False,
    )


class SimulatedRover:
    """`ppmc-sim` + `ppmc-runtime` as real processes, the runtime's GCS link on ``gcs_port``.

    Started directly rather than through `ppmc-sitl` so each test picks its own ports and sees
    each process's output on failure. Lockstep, as in CI: the rover drives faster than real
    time while a mission is active.
    """

    def __init__(
        self,
        model: Path,
        gcs_port: int,
        workdir: Path,
        *,
        map_name: str = "2",
        realtime: bool = False,
        runtime_args: tuple[str, ...] = (),
    ) -> None:
        self.model, self.gcs_port, self.workdir = model, gcs_port, workdir
        self.runtime_args = runtime_args
        self.map_name, self.realtime = map_name, realtime
        self._procs: list[tuple[str, subprocess.Popen[str], Path]] = []

    def _start(self, name: str, argv: list[str]) -> subprocess.Popen[str]:
        log = self.workdir / f"{name}.log"
        proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=open(log, "w"),  # noqa: SIM115 (the child owns it)
            text=True,
            cwd=self.workdir,
            env=_env(),
        )
        self._procs.append((name, proc, log))
        return proc

    def __enter__(self) -> SimulatedRover:
        pace = ["--realtime"] if self.realtime else []
        sim = self._start(
            "sim", [str(BIN / "ppmc-sim"), "--map", self.map_name, "--port", "0", *pace]
        )
        assert sim.stdout is not None
        line = ""
        for _ in range(50):  # pybullet prints its own lines first
            line = sim.stdout.readline()  # "ppmc-sim: listening on udp 127.0.0.1:PORT"
            if not line or "listening on udp" in line:
                break
        if "listening on udp" not in line:
            self.__exit__()
            raise RuntimeError(f"ppmc-sim did not start: {line!r}\n{self.logs()}")
        sim_port = int(line.rsplit(":", 1)[1])
        self._start(
            "runtime",
            [
                str(BIN / "ppmc-runtime"),
                "--model",
                str(self.model),
                "--gcs",
                f"udpout:127.0.0.1:{self.gcs_port}",
                "--vehicle",
                f"127.0.0.1:{sim_port}",
                "--start-yaw",  # ppmc-sim's default start heading
                "0",
                *pace,
                *self.runtime_args,
            ],
        )
        return self

    def logs(self) -> str:
        parts = []
        for name, proc, log in self._procs:
            status = "running" if proc.poll() is None else f"exited {proc.returncode}"
            text = log.read_text() if log.exists() else ""
            parts.append(f"--- {name} ({status}) stderr ---\n{text[-3000:]}")
        return "\n".join(parts)

    def kill(self, name: str) -> None:
        """Kill one process (``sim`` or ``runtime``), e.g. to cut the vehicle link."""
        for own, proc, _ in self._procs:
            if own == name and proc.poll() is None:
                proc.kill()
                proc.wait()

    def check_alive(self) -> None:
        for name, proc, _ in self._procs:
            if proc.poll() is not None:
                raise AssertionError(f"{name} died\n{self.logs()}")

    def __exit__(self, *exc: object) -> None:
        for _, proc, _ in reversed(self._procs):
            if proc.poll() is None:
                proc.terminate()
        for _, proc, _ in self._procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
