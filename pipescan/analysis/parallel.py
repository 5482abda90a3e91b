"""Worker threads that evaluate the defect classifier's blocks for `pipescan analyze --jobs N`.

The main thread reads the cloud, segments its rings and builds the classifier's ring records
(sequential work: the axis window and the light baseline run along the pipe); each block of
rings that falls due goes to a worker thread, which fits the rings' wall backgrounds (a fit per
ring) and applies the rules to the block with a classifier core of its own, same settings
(`services.defect_classifier.core.evaluate_block`: the rules read nothing of the classifier's
state but the sections found earlier, which the main thread checks when it publishes the
blocks, in block order). Which thread evaluated a block does not change a byte of the report.

Threads, not processes: the rules spend their time in numpy's loops, which run without the
interpreter lock, so a block is evaluated beside the segmentation without copying a block of
rings (some 60 MB for a million points) to another process and back, which cost a process pool
a third more CPU time than the work itself (measured on the two-million-point bench cloud).
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace


def default_jobs() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class _Job:
    def __init__(self, future: Future) -> None:
        self.future = future

    def ready(self) -> bool:
        return self.future.done()

    def result(self):
        return self.future.result()  # an exception in the worker is raised here


class BlockThreads:
    """`workers` threads evaluating classifier blocks (a `BlockRunner`). A job works on shallow
    copies of the ring records (the background fit sets fields of the record it fits; the main
    thread keeps its own) with the thread's own core (the rules keep scratch state on it)."""

    def __init__(self, classifier_settings: dict, workers: int) -> None:
        self._settings = dict(classifier_settings)
        self._local = threading.local()
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="pipescan-analyze")
        self.submitted = 0

    def _run(self, rings: list):
        from pipescan.runtime import make_core
        from services.defect_classifier.core import evaluate_block

        core = getattr(self._local, "core", None)
        if core is None:
            core = self._local.core = make_core("defect_classifier", self._settings)
        return evaluate_block(core, [replace(r) for r in rings])  # type: ignore[arg-type]

    def submit(self, rings: list) -> _Job:
        self.submitted += 1
        return _Job(self._pool.submit(self._run, list(rings)))

    def close(self, cancel: bool = False) -> None:
        """Wait for the running blocks; with `cancel` (an error) drop the queued ones."""
        self._pool.shutdown(wait=True, cancel_futures=cancel)

    def __enter__(self) -> "BlockThreads":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(cancel=exc_type is not None)
