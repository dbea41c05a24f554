"""Many captures at once: ``t4d batch MANIFEST -o OUT`` on Dask distributed or a local process pool."""

from transfer4d.batch.executor import DaskExecutor, PoolExecutor, make_executor
from transfer4d.batch.manifest import BatchRow, read_manifest
from transfer4d.batch.runner import run_batch

__all__ = ["BatchRow", "DaskExecutor", "PoolExecutor", "make_executor", "read_manifest", "run_batch"]
