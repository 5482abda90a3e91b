"""Worker processes that evaluate the defect classifier's blocks for `pipescan analyze --jobs N`.

The main process reads the cloud, segments its rings and builds the classifier's ring records
(sequential work: the axis window and the light baseline run along the pipe); each block of
rings that falls due is sent to a worker, which fits the rings' wall backgrounds (a fit per ring)
and applies the rules to the block with a classifier core of the same settings
(`services.defect_classifier.core.evaluate_block`: the rules read nothing of the classifier's
state but the sections found earlier, which the main process checks when it publishes the
blocks, in block order). Which process evaluated a block does not change a byte of the report.

Workers are forked (they inherit the imported modules: no second start-up) and get their jobs
through a queue whose feeder thread writes while the main process goes on segmenting.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import traceback
from typing import Any

from pipescan.errors import PipescanError

_POLL_S = 0.5


def default_jobs() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _worker(settings: dict, jobs: Any, results: Any) -> None:
    from pipescan.runtime import make_core
    from services.defect_classifier.core import evaluate_block

    core = make_core("defect_classifier", settings)
    while True:
        job = jobs.get()
        if job is None:
            break
        job_id, rings = job
        try:
            res = evaluate_block(core, rings)  # type: ignore[arg-type]
        except Exception:  # noqa: BLE001 - reported to the main process, which raises it
            results.put((job_id, None, traceback.format_exc()))
            continue
        del rings
        results.put((job_id, res, None))


class _Job:
    def __init__(self, pool: "BlockPool", job_id: int) -> None:
        self.pool = pool
        self.job_id = job_id

    def ready(self) -> bool:
        return self.pool._ready(self.job_id, block=False)

    def result(self):
        self.pool._ready(self.job_id, block=True)
        return self.pool._done.pop(self.job_id)


class BlockPool:
    """`workers` forked processes evaluating classifier blocks (a `BlockRunner`)."""

    def __init__(self, classifier_settings: dict, workers: int) -> None:
        ctx = mp.get_context("fork")
        self._jobs = ctx.Queue()
        self._results = ctx.Queue()
        self._done: dict[int, Any] = {}
        self._next = 0
        self._procs = [ctx.Process(target=_worker, args=(classifier_settings, self._jobs, self._results),
                                   name=f"pipescan-analyze-{k}", daemon=True) for k in range(workers)]
        for p in self._procs:
            p.start()

    def submit(self, rings: list) -> _Job:
        job_id = self._next
        self._next += 1
        self._jobs.put((job_id, rings))
        return _Job(self, job_id)

    def _ready(self, job_id: int, block: bool) -> bool:
        while job_id not in self._done:
            try:
                got_id, res, error = self._results.get(timeout=_POLL_S) if block else self._results.get_nowait()
            except queue.Empty:
                if not block:
                    return False
                dead = [p for p in self._procs if not p.is_alive()]
                if dead:
                    raise PipescanError(f"an analysis worker process ended (exit code {dead[0].exitcode}) "
                                        "before its block was done")
                continue
            if error is not None:
                raise PipescanError(f"an analysis worker failed:\n{error}")
            self._done[got_id] = res
        return True

    def close(self, cancel: bool = False) -> None:
        """Stop the workers: after their queued blocks, or at once when `cancel` (an error)."""
        if not cancel:
            for _ in self._procs:
                self._jobs.put(None)
        for p in self._procs:
            if not cancel:
                p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join()
        self._jobs.cancel_join_thread() if cancel else None
        self._jobs.close()
        self._results.close()

    def __enter__(self) -> "BlockPool":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(cancel=exc_type is not None)
