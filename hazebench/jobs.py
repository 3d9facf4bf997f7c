"""Jobs K of N: one generation or evaluation cut across independent jobs of a scheduler.

``hazebench generate --shard K/N`` and ``hazebench evaluate --shard K/N`` make job K of N's
share of the work; ``hazebench merge`` joins the shares into what one machine would have made,
byte for byte. K is 1-based, ``1 <= K <= N``, so a SLURM array ``--array=1-N`` passes
``$SLURM_ARRAY_TASK_ID/N`` as it is (a 0-based index, such as Kubernetes'
``$JOB_COMPLETION_INDEX``, passes ``$((JOB_COMPLETION_INDEX + 1))/N``).

The work is a list of ``count`` items in a fixed order (a dataset's shards of frames, split
after split; the tuples an evaluation scores, in manifest order), and job K takes the K-th of
N contiguous blocks of it, :meth:`Job.block`: items ``floor((K - 1) count / N)`` up to
``floor(K count / N)``, so blocks differ in length by one item at most and every item has one
job (:func:`job_of`). Nothing else enters the choice: the same K/N takes the same items on any
machine, in any order of start.

Jobs that share a folder write it safely together: each writes only its own items' files, and
the files that they share (the plan) are created once, by whichever job comes first
(:func:`claim_json`), and compared by the others.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import secrets
import time
from pathlib import Path
from typing import Any

from hazebench import _io

__all__ = ["Job", "JobError", "parse_job", "job_of", "claim_json"]


class JobError(ValueError):
    """A ``K/N`` that names no job."""


# ASCII digits only (Python's \d takes any script's: "١/٣" is no job), at most 7 of them
_JOB = re.compile(r"\s*(-?[0-9]{1,7})\s*/\s*(-?[0-9]{1,7})\s*", re.ASCII)
MAX_JOBS = 100_000  # far beyond any scheduler's array; a shard or tuple per job at most anyway


@dataclasses.dataclass(frozen=True)
class Job:
    """Job ``k`` (1-based) of ``n``."""

    k: int
    n: int

    def __post_init__(self) -> None:
        for v in (self.k, self.n):
            if isinstance(v, bool) or not isinstance(v, int):
                raise JobError(f"a job is K/N with integers K and N, got {self.k!r}/{self.n!r}")
        if not 1 <= self.n <= MAX_JOBS:
            raise JobError(f"--shard {self.k}/{self.n}: N, the number of jobs, must be 1 to {MAX_JOBS}")
        if not 1 <= self.k <= self.n:
            hint = (" (K is 1-based: with a 0-based index pass $((INDEX + 1))/N, or use #SBATCH --array=1-N)"
                    if self.k == 0 else "")
            raise JobError(f"--shard {self.k}/{self.n}: K must be 1 to {self.n}{hint}")

    def __str__(self) -> str:
        return f"{self.k}/{self.n}"

    def block(self, count: int) -> range:
        """The indices of this job's items among ``count``: the K-th of N contiguous blocks."""
        return range(count * (self.k - 1) // self.n, count * self.k // self.n)


def parse_job(value: str | Job | None) -> Job | None:
    """``"K/N"`` (or a :class:`Job`, or None for a one-machine run) as a :class:`Job`.

    Raises
    ------
    JobError
        Not of the form K/N with integers, or K outside 1..N (named, with the 1-based hint
        where K is 0).
    """
    if value is None or isinstance(value, Job):
        return value
    m = _JOB.fullmatch(str(value))
    if m is None:
        raise JobError(f"--shard takes K/N, job K of N jobs with 1 <= K <= N (e.g. 2/8, or "
                       f"$SLURM_ARRAY_TASK_ID/8), got {str(value)!r}")
    return Job(int(m.group(1)), int(m.group(2)))


def job_of(index: int, count: int, n: int) -> Job:
    """The job of ``n`` whose block of ``count`` items holds item ``index``."""
    return next(Job(k, n) for k in range(1, n + 1) if index < count * k // n)


def claim_json(path: Path, obj: Any) -> Any:
    """Write ``obj`` as JSON to ``path`` unless the file is there already, then return what
    ``path`` holds: ``obj`` for the first of several jobs, the first one's for the others.

    The file is written under a temporary name and hard-linked to ``path``, which fails where
    ``path`` exists: no job ever replaces another's file, and no job reads a half-written one.
    (The temporary's name carries a random part beside the process id: jobs on different
    machines of a shared file system can have the same process id.) A file system without
    hard links gets an exclusive create instead, and readers wait for the writer to finish.
    """
    data = (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode("utf-8")
    tmp = path.with_name(f".{path.name}{_io.TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    try:
        os.link(tmp, path)
    except FileExistsError:
        pass
    except OSError:  # no hard links here: create exclusively and write in place
        with contextlib.suppress(FileExistsError):
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
    finally:
        tmp.unlink(missing_ok=True)
    deadline = time.monotonic() + 30
    while True:
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:  # another job still writing it (exclusive create only)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
