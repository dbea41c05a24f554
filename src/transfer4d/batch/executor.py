"""Where the rows of a batch (or the sequences of a benchmark) run: Dask distributed, or local processes.

Both run one task per item in a process of its own kind and yield ``(item, result)`` as items finish; a task that
raises yields its exception instead, so one failing item never stops the others:

- ``DaskExecutor``: a ``distributed.LocalCluster`` sized to this machine (one single-threaded worker process per
  core, the memory split between them), or a running scheduler (``tcp://HOST:8786``: a SLURM allocation through
  dask-jobqueue, a Kubernetes cluster through dask-kubernetes). A worker that exceeds its memory limit is restarted
  by its nanny; the item it ran fails (``allowed-failures`` 0: it is not retried on another worker to kill that
  too).
- ``PoolExecutor``: ``concurrent.futures`` processes, a fresh one per item; a memory limit caps each process's
  data segment (``RLIMIT_DATA``), so a row that needs more gets a ``MemoryError``; a process that dies breaks the
  pool, after which the rest run one pool each so that only the item that kills its process fails.

Dask is an optional extra (``pip install transfer4d[cluster]``), imported only when used.
"""

from __future__ import annotations

import importlib.util
import logging
import multiprocessing
import os
import re
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed

from transfer4d.errors import InputError

log = logging.getLogger(__name__)

ENGINES = ("auto", "dask", "pool")
CLUSTER_HINT = "pip install 'transfer4d[cluster]' (Dask distributed) for the cluster backend"
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgt]?i?b?)?\s*$", re.IGNORECASE)
_DECIMAL = {"k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}
_BINARY = {"k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


def parse_memory(text: str | None) -> int | None:
    """``"8GB"``, ``"1.5GiB"``, ``"500M"`` or bytes → bytes (None stays None, meaning: split the machine's memory)."""
    if text is None:
        return None
    match = _SIZE.match(str(text))
    if not match:
        raise InputError(f"--memory-limit must be a size such as 8GB or 1.5GiB, got {text!r}")
    unit = (match.group(2) or "").lower()
    prefix = unit[:1] if unit[:1] in _DECIMAL else ""
    factor = 1 if not prefix else (_BINARY if "i" in unit else _DECIMAL)[prefix]
    size = int(float(match.group(1)) * factor)
    if size <= 0:
        raise InputError(f"--memory-limit must be positive, got {text!r}")
    return size


def machine_memory() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


class PoolExecutor:
    """Local processes (spawned, one per item), ``workers`` at a time."""

    name = "pool"

    def __init__(self, workers: int | None = None, memory_limit: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.memory_limit = memory_limit

    def describe(self) -> str:
        limit = f", {self.memory_limit / 1e9:.1f} GB each" if self.memory_limit else ""
        return f"local process pool, {self.workers} worker(s){limit}"

    def _pool(self, workers: int) -> ProcessPoolExecutor:
        context = multiprocessing.get_context("spawn")
        return ProcessPoolExecutor(
            max_workers=workers, mp_context=context, max_tasks_per_child=1, initializer=_limit_memory,
            initargs=(self.memory_limit,),
        )  # fmt: skip

    def map_unordered(self, fn: Callable, items: list) -> Iterator[tuple[object, object]]:
        pending = list(range(len(items)))
        done: set[int] = set()
        broken = False
        pool = self._pool(self.workers)
        try:
            futures = {pool.submit(fn, items[i]): i for i in pending}
            for future in as_completed(futures):
                i = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # noqa: BLE001 — the task's error is its result; the others go on
                    if type(exc).__name__ == "BrokenProcessPool":
                        broken = True
                        continue
                    result = exc
                done.add(i)
                yield items[i], result
        finally:  # Ctrl-C (or a consumer that stops): queued items are cancelled, not waited for
            pool.shutdown(wait=True, cancel_futures=True)
        if broken:  # a process died and took the pool with it: the rest one pool each, so only the killer fails
            for i in (i for i in pending if i not in done):
                with self._pool(1) as pool:
                    try:
                        result = pool.submit(fn, items[i]).result()
                    except Exception as exc:  # noqa: BLE001
                        result = RuntimeError(f"worker process died ({type(exc).__name__}: {exc})")
                yield items[i], result

    def close(self) -> None:
        pass


def _limit_memory(limit: int | None) -> None:
    if limit:
        import resource

        resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))


class DaskExecutor:
    """A Dask distributed cluster: local (``LocalCluster``) unless ``scheduler`` names a running one."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, memory_limit: int | None = None):
        if not dask_available():
            raise InputError(f"the Dask backend is not installed: {CLUSTER_HINT}")
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")  # read when distributed is first imported
        import dask
        from distributed import Client, LocalCluster

        # a row that kills its worker (out of memory) fails; it is not handed to another worker to kill that too.
        # Local workers get this process's environment, as the pool's processes do: Dask's own default pins
        # OpenMP/BLAS to one thread and trims malloc eagerly, which made every benchmark sequence ~25% slower here
        # (a worker alone on the machine could not use the idle core, and numpy's temporaries were re-faulted).
        dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.nanny.pre-spawn-environ": {}})
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            self.where = f"Dask scheduler {scheduler}"
        else:
            workers = max(1, workers or os.cpu_count() or 1)
            limit = memory_limit or machine_memory() // workers
            self.cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, memory_limit=limit,
                dashboard_address=":0", silence_logs=logging.CRITICAL,  # no fixed port to collide on
            )  # fmt: skip
            self.client = Client(self.cluster)
            self.where = f"Dask LocalCluster, {workers} worker(s), {limit / 1e9:.1f} GB each"

    def describe(self) -> str:
        return self.where

    def map_unordered(self, fn: Callable, items: list) -> Iterator[tuple[object, object]]:
        from distributed import as_completed as dask_completed

        futures = {self.client.submit(fn, item, pure=False): i for i, item in enumerate(items)}
        for future in dask_completed(list(futures)):
            i = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 — KilledWorker (out of memory), a lost worker, the task's own
                result = exc
            yield items[i], result

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(
    engine: str = "auto", *, scheduler: str | None = None, workers: int | None = None, memory_limit: int | None = None
):
    """The executor for ``--engine`` (auto: Dask when installed or when a scheduler is named, else the pool)."""
    if engine not in ENGINES:
        raise InputError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if scheduler and engine == "pool":
        raise InputError("--scheduler needs the Dask engine (drop --engine pool)")
    if engine == "dask" or scheduler or (engine == "auto" and dask_available()):
        return DaskExecutor(scheduler, workers, memory_limit)
    if engine == "auto":
        log.warning("Dask is not installed: rows run in a local process pool (%s)", CLUSTER_HINT)
    return PoolExecutor(workers, memory_limit)
