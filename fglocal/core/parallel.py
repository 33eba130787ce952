"""Mapping a function over chunks of work: in this process, on local cores, or on a Dask cluster.

One mechanism for every batch fglocal runs (the network's SDP initializations; sweeps): no
home-made scheduler. ``map_chunks(func, chunks, workers=..., dask=...)`` returns
``[func(chunk) for chunk in chunks]`` in order, whichever way it ran:

- ``dask`` given: ``dask.distributed`` (``"local"`` starts a LocalCluster of ``workers`` single-threaded
  processes for this call; anything else is a scheduler address, ``tcp://host:8786``);
- else ``workers > 1``: ``concurrent.futures.ProcessPoolExecutor`` (spawned processes, so no
  forked solver threads; each process pays the imports and the SDP compilation once);
- else serially here.

``func`` must be a module-level function and the chunks picklable.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

from fglocal.errors import InputError


def available_cores() -> int:
    """Cores this process may use (the affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def split(items: Sequence, num_chunks: int) -> list[list]:
    """``items`` in ``num_chunks`` contiguous chunks of near-equal size (order kept, none empty)."""
    num_chunks = max(1, min(num_chunks, len(items)))
    size, extra = divmod(len(items), num_chunks)
    chunks, start = [], 0
    for c in range(num_chunks):
        stop = start + size + (1 if c < extra else 0)
        chunks.append(list(items[start:stop]))
        start = stop
    return chunks


def map_chunks(func: Callable, chunks: Sequence, workers: int = 1, dask: str | None = None) -> list:
    """``[func(c) for c in chunks]``, serially, on ``workers`` local processes, or on Dask."""
    if workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    if dask is not None:
        return _map_dask(func, chunks, workers, dask)
    if workers == 1 or len(chunks) <= 1:
        return [func(chunk) for chunk in chunks]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(func, chunks))


def _map_dask(func: Callable, chunks: Sequence, workers: int, address: str) -> list:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--dask needs the 'distributed' package; pip install distributed") from None
    if address == "local":
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, Client(cluster) as client:
            return client.gather(client.map(func, list(chunks), pure=False))
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--dask {address}: cannot reach the Dask scheduler ({exc}); check the address or use --dask local") from None
    with client:
        return client.gather(client.map(func, list(chunks), pure=False))
