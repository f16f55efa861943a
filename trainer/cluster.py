"""Ray for ``ppmc-eval --ray`` and ``ppmc-sweep``: a session on a cluster, and trials as tasks.

Ray is optional (the ``cluster`` extra: ``pip install '.[cluster]'``); nothing outside this
module, ``trainer.sweep`` and the trials' ``ray`` path imports it, and the runtime packages never
do. :func:`ray_session` joins a running cluster (``auto`` or ``HOST:PORT``) or, without an
address, starts a Ray on this machine for the duration of the command and stops it after (the
embedded default: one machine needs no ``ray start``).

An evaluation's trials run as one Ray task each (:func:`ray_trial_runner`). The model travels
with them: the files that loading it reads (an ONNX file, or a run folder's ``config.yaml``,
model zip and reward normalizer) go into Ray's object store once, and each node writes them into
a cache folder named by their digest before its first trial, so the nodes need the project
installed but not the driver's files. Each worker process keeps the loaded policy and an env per
map between trials, as a pool worker does, so a trial on Ray computes exactly what it computes in
the local pool (``tests/trainer/test_ray.py`` compares them to the bit).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from trainer.evaluation.protocol import EvalSpec, TrialResult

INSTALL_HINT = (
    "--ray needs Ray, which is not installed: pip install 'ppmc-rover[cluster]' "
    "(in a checkout: pip install -e '.[cluster]')"
)
_ADDRESS = re.compile(r"(auto|(ray://)?[A-Za-z0-9_.\-]+:\d{1,5})")

Task = tuple[str, tuple[tuple[float, float], ...], str, int]
"""One trial: (case, its waypoints, map, seed), as the local pool takes it."""

ModelBundle = tuple[str, dict[str, bytes]] | None
"""A model's files: (the model's path inside the bundle, {relative path: content}); None for
``scripted``, which has none."""


def require_ray() -> None:
    """Raise a one-line ``ValueError`` that says what to install when Ray is missing."""
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError(INSTALL_HINT) from None


@dataclass(frozen=True)
class RaySettings:
    """Where Ray work runs.

    ``address``: a cluster to join, ``auto`` (the cluster this machine's ``ray start`` joined) or
    ``HOST:PORT`` of its head (``ray://HOST:PORT`` through the Ray client); ``None`` starts a Ray
    on this machine for the command's duration with ``num_cpus`` CPUs (0: all cores), which then
    sets how many trials run at once.
    """

    address: str | None = None
    num_cpus: int = 0

    def __post_init__(self) -> None:
        if self.address is not None and not _ADDRESS.fullmatch(self.address):
            raise ValueError(
                "--ray address must be auto or HOST:PORT (e.g. 10.0.0.5:6379), "
                f"got {self.address!r}"
            )
        if self.num_cpus < 0:
            raise ValueError(f"Ray's CPUs must be >= 0, got {self.num_cpus}")


@contextlib.contextmanager
def ray_session(settings: RaySettings) -> Iterator[None]:
    """Ray for the block: joined or started per ``settings``, disconnected (and a started one
    stopped) after. Inside a process already connected (a benchmark, a test) it uses that
    connection and leaves it open."""
    require_ray()
    import ray

    if ray.is_initialized():
        yield
        return
    # Workers' output (pybullet's banner, per-trial warnings) stays in each node's Ray logs;
    # what fails comes back with ray.get.
    common: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    if settings.address is None:  # "local": a new Ray even where a cluster runs on this machine
        cpus = settings.num_cpus or os.cpu_count()
        ray.init(address="local", num_cpus=cpus, include_dashboard=False, **common)
    else:
        _check_reachable(settings.address)
        try:
            ray.init(address=settings.address, **common)
        except ConnectionError as error:  # auto: no cluster on this machine
            first = str(error).splitlines()[0]
            raise ValueError(
                f"cannot join the Ray cluster at {settings.address}: {first}"
            ) from None
    try:
        yield
    finally:
        ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Refuse, in one line, a HOST:PORT that nothing answers at: Ray itself would retry for
    minutes before it gives up."""
    if address == "auto":
        return
    host, port = address.removeprefix("ray://").rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise ValueError(
            f"cannot join the Ray cluster at {address}: nothing answers there ({error}); "
            "is `ray start --head` running on that machine?"
        ) from None


def model_bundle(model: str) -> ModelBundle:
    """The files that loading MODEL reads (``trainer.evaluation.trials.load_policy``)."""
    if model == "scripted":
        return None
    path = Path(model)
    if path.suffix == ".onnx":
        return path.name, {path.name: path.read_bytes()}
    from trainer.export import find_trained_model

    trained = find_trained_model(path)
    root = (trained.run_dir or trained.model_path.parent).resolve()
    files = [root / "config.yaml", trained.model_path, trained.normalizer_path]
    content = {str(f.resolve().relative_to(root)): f.read_bytes() for f in files if f is not None}
    return str(path.resolve().relative_to(root)), content


def materialize(bundle: ModelBundle, cache: Path | None = None) -> str:
    """The model path on this node: the bundle written (once per node, atomically) into
    ``cache/DIGEST/``; ``scripted`` for no bundle."""
    if bundle is None:
        return "scripted"
    inside, files = bundle
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name])
    cache = cache or Path(tempfile.gettempdir()) / "ppmc-models"
    folder = cache / digest.hexdigest()[:20]
    if not folder.is_dir():
        cache.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=cache))
        for name, data in files.items():
            (staging / name).parent.mkdir(parents=True, exist_ok=True)
            (staging / name).write_bytes(data)
        try:
            staging.rename(folder)
        except OSError:  # another worker of this node wrote it first
            shutil.rmtree(staging, ignore_errors=True)
    return str(folder / inside)


_models: dict[str, str] = {}
"""A Ray worker's materialized models: the bundle's object id -> its path on this node."""


def _ray_trial(spec: EvalSpec, bundle_ref: list[Any], task: Task) -> TrialResult:
    """One trial in a Ray worker: the model fetched and written once per worker and node, the
    policy and the map's env kept between trials (``trials.run_task``)."""
    import ray

    from trainer.evaluation.trials import run_task

    key = bundle_ref[0].hex()
    if key not in _models:
        _models[key] = materialize(ray.get(bundle_ref[0]))
    return run_task(replace(spec, model=_models[key]), task)


@contextlib.contextmanager
def ray_trial_runner(
    spec: EvalSpec, in_flight: int = 0
) -> Iterator[Callable[[Iterable[Task]], Iterator[TrialResult]]]:
    """``run(tasks)``: each task a Ray task on the connected cluster, results as they end (the
    local pool's ``imap_unordered``). ``in_flight``: at most this many trials submitted at once
    (0: all; Ray runs as many as the cluster has CPUs). Trials still running when the block ends
    are cancelled."""
    import ray

    bundle_ref = ray.put(model_bundle(spec.model))
    spec_ref = ray.put(spec)
    remote = ray.remote(num_cpus=1, max_retries=1)(_ray_trial)
    pending: list[Any] = []

    def run(tasks: Iterable[Task]) -> Iterator[TrialResult]:
        todo = iter(tasks)
        limit = in_flight or None
        while True:
            while limit is None or len(pending) < limit:
                task = next(todo, None)
                if task is None:
                    break
                pending.append(remote.remote(spec_ref, [bundle_ref], task))
            if not pending:
                return
            done, rest = ray.wait(pending, num_returns=1)
            pending[:] = rest
            yield ray.get(done[0])

    try:
        yield run
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
