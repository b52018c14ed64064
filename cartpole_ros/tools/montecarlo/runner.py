"""Scale-out on Dask distributed: a LocalCluster by default, or an existing scheduler.

Cases are submitted as Dask futures and collected with ``as_completed``: each result
is handed to ``on_result`` (which appends it to the table) the moment its case
finishes.  The shared inputs (designs, nominal rig, scenario) are scattered once to
every worker.  Ctrl-C (KeyboardInterrupt) cancels what has not finished and returns
what has; the caller writes the table and says so.

Dask is the engine: no process pool or job queue of our own.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, TextIO

from cartpole_ros.core.errors import CartpoleError


class ClusterError(CartpoleError):
    """The Dask cluster cannot be started or reached (names the option)."""


@dataclass
class Cluster:
    client: Any
    cluster: Any | None  # the LocalCluster we started (None: an existing scheduler)
    description: str

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def parse_scheduler(text: str) -> str:
    if not text.startswith(("tcp://", "tls://", "inproc://", "ucx://")) or "://" == text[-3:]:
        raise ClusterError(f"--scheduler {text!r}: expected an address like tcp://HOST:PORT")
    return text


def open_cluster(scheduler: str | None = None, workers: int | None = None, timeout_s: float = 30.0) -> Cluster:
    """A Dask client: on ``scheduler`` (waiting for ``workers`` workers when given), else on a
    new LocalCluster of ``workers`` processes (default: one per core), one thread each."""
    from distributed import Client, LocalCluster

    if workers is not None and workers < 1:
        raise ClusterError(f"--workers must be >= 1, got {workers}")
    if scheduler:
        parse_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"--scheduler {scheduler}: cannot connect ({exc})".replace("\n", " ")) from None
        if workers:
            try:
                client.wait_for_workers(workers, timeout=timeout_s)
            except TimeoutError:
                have = len(client.scheduler_info().get("workers", {}))
                client.close()
                raise ClusterError(f"--scheduler {scheduler}: {have} worker(s) after {timeout_s:g} s, "
                                   f"--workers asked for {workers}") from None
        n = len(client.scheduler_info().get("workers", {}))
        return Cluster(client, None, f"Dask scheduler {scheduler} ({n} workers)")
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, scheduler_port=0)
    client = Client(cluster)
    return Cluster(client, cluster, f"Dask LocalCluster, {n} worker process{'es' if n != 1 else ''}, 1 thread each")


class Progress:
    """One self-rewriting status line on a terminal; nothing when the stream is not a TTY."""

    def __init__(self, total: int, stream: TextIO | None = None, label: str = "cases", every_s: float = 0.25):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.label, self.every_s = total, label, every_s
        self.done = self.held = 0
        self.t0 = time.monotonic()
        self._last = 0.0

    def update(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.held += bool(row.get("held"))
        now = time.monotonic()
        if self.enabled and (now - self._last >= self.every_s or self.done == self.total):
            self._last = now
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            self.stream.write(f"\r[{self.done}/{self.total}] {rate:.1f} {self.label}/s, held "
                              f"{100 * self.held / self.done:.0f} %, {eta:.0f} s left   ")
            self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self.done:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class RunOutcome:
    rows: list[dict[str, Any]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    interrupted: bool = False
    wall_s: float = 0.0


def run_all(cluster: Cluster, fn: Callable[..., dict[str, Any]], items: Sequence[Any], shared: Sequence[Any],
            on_result: Callable[[dict[str, Any]], None], progress: Progress | None = None,
            kwargs_for: Callable[[int, Any], dict[str, Any]] | None = None) -> RunOutcome:
    """``fn(item, *shared, **kwargs_for(i, item))`` for every item on the cluster, results as they finish.

    A task that raises is recorded in ``errors`` (its message) and the run goes on.
    """
    from distributed import as_completed

    client = cluster.client
    out = RunOutcome()
    t0 = time.monotonic()
    futures = []
    try:
        # One future per shared input (wrapped: scatter() would split a dict into one future per key);
        # hash=False: a later run's scatter of equal data must not share (and then release) these keys.
        handles = [client.scatter([s], broadcast=True, hash=False)[0] for s in shared]
        for i, item in enumerate(items):
            futures.append(client.submit(fn, item, *handles, pure=False, **(kwargs_for(i, item) if kwargs_for else {})))
        for fut in as_completed(futures):
            if fut.status != "finished":
                exc = fut.exception() if fut.status == "error" else f"task {fut.status}"
                out.errors.append(str(exc).replace("\n", " "))
                if progress is not None:
                    progress.update({})
                continue
            row = fut.result()
            out.rows.append(row)
            on_result(row)
            if progress is not None:
                progress.update(row)
    except KeyboardInterrupt:
        out.interrupted = True
        try:
            client.cancel(futures)
        except Exception:  # noqa: BLE001 - the cluster may already be going down with the signal
            pass
    finally:
        out.wall_s = time.monotonic() - t0
        if progress is not None:
            progress.finish()
    return out


__all__ = ["Cluster", "ClusterError", "open_cluster", "run_all", "Progress", "RunOutcome", "parse_scheduler"]
