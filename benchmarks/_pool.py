"""Tasks in this process (one worker) or in a pool of spawned single-thread processes, with
progress: the benchmarks' one way of spreading poses over cores."""

from __future__ import annotations

import sys


class WorkerPool:
    """``init(*init_args)`` once per worker, then ``work(task)`` for each task.

    Parameters
    ----------
    init, work : callable
        Module-level functions (a spawned worker imports them by name).
    init_args : tuple
        ``init``'s arguments (picklable).
    workers : int
        Processes; 1 runs every task in this process.
    """

    def __init__(self, init, init_args: tuple, work, workers: int):
        self.workers = max(1, int(workers))
        self.work = work
        self.pool = None
        if self.workers == 1:
            init(*init_args)
        else:
            import multiprocessing as mp

            self.pool = mp.get_context("spawn").Pool(self.workers, init, init_args)

    def map(self, tasks, label: str) -> list:
        """Every task's result, in the order they finish; a progress bar on stderr."""
        from tqdm import tqdm

        tasks = list(tasks)
        it = map(self.work, tasks) if self.pool is None else self.pool.imap_unordered(self.work, tasks, chunksize=1)
        return list(tqdm(it, total=len(tasks), desc=label, file=sys.stderr, mininterval=2.0))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
