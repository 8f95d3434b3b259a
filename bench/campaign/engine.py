"""Where samples run: on Dask (a LocalCluster or an existing scheduler) or in this process.

An engine turns an iterator of SampleTasks into an iterator of finished
samples' rows, in completion order. The Dask engine keeps a bounded window of
tasks in flight (a few per worker thread), submits the next one as each
finishes (``as_completed``), and sends the base scenario to every worker once
(``scatter``), so a task carries only its overrides. Closing the iterator
(Ctrl-C, an error) cancels what is in flight. The in-process engine
(``--workers 0``) runs the same task function one after the other: for
debugging, and where starting worker processes is not worth it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
from collections.abc import Callable, Iterator, Mapping
from itertools import islice
from typing import Any

from skidbench.bench.campaign.runner import STATUS_FAILED, Row, SampleTask, run_task, task_rows
from skidbench.dbc.errors import SkidbenchError

TaskFunction = Callable[[Mapping[str, Any], SampleTask], list[Row]]
WORKER_WAIT_S = 60.0
"""How long a campaign on an existing scheduler waits for its first worker."""


def default_workers() -> int:
    """One worker process per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class EngineError(SkidbenchError, RuntimeError):
    """The engine cannot start (no scheduler at the address, no workers, ...)."""


class SerialEngine:
    """Every sample in this process, one after the other."""

    description = "in this process (no Dask)"
    threads = 1

    def __init__(self, function: TaskFunction = run_task) -> None:
        self.function = function

    def results(self, base: Mapping[str, Any], tasks: Iterator[SampleTask]
                ) -> Iterator[list[Row]]:
        for task in tasks:
            yield self.function(base, task)

    def close(self) -> None:
        pass


@contextlib.contextmanager
def _workers_ignore_sigint():
    """Worker processes started in here ignore SIGINT (an ignored signal stays ignored
    across exec, and Python then installs no KeyboardInterrupt handler): Ctrl-C on a
    terminal reaches the whole process group, and only this process should act on it,
    by cancelling the tasks and closing the cluster."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to inherit
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _worker_check() -> str:
    """Run on every worker: the project must import there (and be the same version)."""
    from importlib.metadata import version

    import skidbench.bench.campaign.runner
    import skidbench.bench.report  # noqa: F401  (imported by the first run otherwise)

    return version("skidbench")


class DaskEngine:
    """Samples as Dask tasks: a LocalCluster of ``workers`` processes, or ``scheduler``."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 function: TaskFunction = run_task, window_per_thread: int = 2,
                 connect_timeout: str = "10s") -> None:
        from distributed import Client, LocalCluster

        self.function = function
        self.window_per_thread = window_per_thread
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=connect_timeout)
                self.description = f"Dask scheduler {scheduler}"
            else:
                n = workers or default_workers()
                with _workers_ignore_sigint():
                    self.cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                                                processes=True, dashboard_address=None,
                                                silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
                self.description = f"Dask LocalCluster, {n} worker process(es)"
        except OSError as exc:  # unreachable address, timeout
            self.close()
            raise EngineError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            self.close()
            raise EngineError(f"no Dask worker joined {scheduler} within "
                              f"{WORKER_WAIT_S:g} s (start one with: dask worker "
                              f"{scheduler})") from None
        self._check_workers()

    def _check_workers(self) -> None:
        from importlib.metadata import version

        try:
            versions = self.client.run(_worker_check)
        except Exception as exc:
            self.close()
            raise EngineError(f"a Dask worker cannot run skidbench ({type(exc).__name__}: "
                              f"{exc}); install the project on every worker host") from None
        mine = version("skidbench")
        other = {w: v for w, v in versions.items() if v != mine}
        if other:
            self.close()
            w, v = next(iter(other.items()))
            raise EngineError(f"Dask worker {w} has skidbench {v}, this host {mine}: "
                              "install the same version everywhere")

    @property
    def threads(self) -> int:
        return max(sum(self.client.nthreads().values()), 1)

    def results(self, base: Mapping[str, Any], tasks: Iterator[SampleTask]
                ) -> Iterator[list[Row]]:
        from distributed import as_completed

        # in a list: a dict would be scattered value by value
        [base_future] = self.client.scatter([dict(base)], broadcast=True, hash=False)
        pending = {}
        done = as_completed()

        def submit(task: SampleTask) -> None:
            fut = self.client.submit(self.function, base_future, task, pure=False,
                                     key=f"skidbench-sample-{task.sample}-{os.urandom(4).hex()}")
            pending[fut.key] = (fut, task)
            done.add(fut)

        try:
            for task in islice(tasks, self.window_per_thread * self.threads):
                submit(task)
            for fut in done:
                _, task = pending.pop(fut.key)
                if fut.status == "finished":
                    rows = fut.result()
                else:  # a lost worker, a task that could not be unpickled, ...
                    try:
                        exc = fut.exception()
                    except Exception as err:  # e.g. cancelled by the scheduler
                        exc = err
                    rows = task_rows(task, STATUS_FAILED,
                                     f"{type(exc).__name__}: {' '.join(str(exc).split())}")
                fut.release()
                for nxt in islice(tasks, 1):
                    submit(nxt)
                yield rows
        finally:
            if pending:
                self.client.cancel([f for f, _ in pending.values()], force=True)

    def close(self) -> None:
        """Close the client and the local cluster. What Dask's scheduler and tornado log
        while a cluster is torn down mid-task (a Ctrl-C or SIGTERM: callbacks of
        cancelled tasks, closed comms) is noise to the user, who was told in one line
        what stopped: those loggers are quiet for the close."""
        quiet = [logging.getLogger(name) for name in ("distributed", "tornado")]
        levels = [log.level for log in quiet]
        for log in quiet:
            log.setLevel(logging.CRITICAL)
        try:
            client = getattr(self, "client", None)
            if client is not None:
                client.close()
            if self.cluster is not None:
                self.cluster.close()
        finally:
            for log, level in zip(quiet, levels, strict=True):
                log.setLevel(level)
