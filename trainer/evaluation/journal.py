"""``trials.jsonl``: every trial of an evaluation, appended as it ends.

A full evaluation takes most of an hour on two cores, so ``ppmc-eval`` writes each trial to the
journal in its output folder as the trial ends, and ``--resume`` runs only the trials that the
journal does not hold yet (after a crash, Ctrl-C or a killed job). The first line is a header of
what the trials depend on; a journal whose header differs holds another evaluation's trials.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np

from sim_vehicle.settings import SimSettings
from trainer.evaluation.protocol import EvalSpec, TrialResult


def _header(spec: EvalSpec) -> dict[str, Any]:
    """What a journal's trials depend on: the spec, the evaluation physics and, for a model
    file, its content."""
    model = Path(spec.model)
    digest = hashlib.sha256(model.read_bytes()).hexdigest() if model.is_file() else None
    header = {
        "spec": asdict(spec),
        "physics": asdict(SimSettings()),
        "profile": spec.profile.to_dict(),
        "model_sha256": digest,
    }
    return dict(json.loads(json.dumps(header)))


def trial_record(result: TrialResult) -> str:
    """One journal line: the trial, its path rounded to 0.1 mm."""
    return json.dumps(asdict(result) | {"path_xyz_m": np.round(result.path_xyz_m, 4).tolist()})


def _read(journal: Path, header: dict[str, Any]) -> list[TrialResult]:
    lines = journal.read_text().splitlines()
    if not lines or json.loads(lines[0]) != header:
        raise ValueError(
            f"{journal} holds the trials of another evaluation (model, maps, cases, trials, seed, "
            "stuck time, recovery, physics or profile differ); use another --out, or leave out "
            "--resume to start afresh"
        )
    done = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            record = json.loads(line)
            record["path_xyz_m"] = [tuple(p) for p in record["path_xyz_m"]]
            done.append(TrialResult(**record))
        except (ValueError, TypeError, KeyError):
            if i == len(lines):  # the last line of a killed run may be cut off
                break
            raise ValueError(f"{journal}:{i} is not a trial record") from None
    return done


@contextlib.contextmanager
def open_journal(
    journal: Path | None, spec: EvalSpec, resume: bool
) -> Iterator[tuple[IO[str], list[TrialResult]]]:
    """The journal, locked and rewritten (header, then the trials kept with ``resume``, without
    a cut-off last line), and those trials; with no journal, a sink and no trials. The lock
    refuses a second evaluation into the same folder, whose records would mix with this one's."""
    if journal is None:
        with open(os.devnull, "w") as log:
            yield log, []
        return
    journal.parent.mkdir(parents=True, exist_ok=True)
    had_trials = journal.exists() and journal.stat().st_size > 0
    with open(journal, "a") as log:
        try:
            fcntl.flock(log, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(
                f"{journal} is being written by another evaluation; wait for it to end or use "
                "another --out"
            ) from None
        header = _header(spec)
        results = _read(journal, header) if resume and had_trials else []
        log.truncate(0)
        log.write(
            "".join(f"{line}\n" for line in [json.dumps(header), *map(trial_record, results)])
        )
        log.flush()
        yield log, results
