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

No orphans: every local worker asks the kernel to end it when its parent dies (Linux
``PR_SET_PDEATHSIG``; even a SIGKILL of the parent then ends the workers), and an interrupted
map (Ctrl-C, SIGTERM) terminates its workers instead of waiting for their current task.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from fglocal.errors import InputError

#: prctl option: the signal a process receives when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None = None) -> None:
    """Ask the kernel to send this process SIGTERM when its parent dies (Linux; elsewhere nothing).

    A worker still starting up when its parent is killed sets the request after the death, which
    the kernel then never signals: given the parent's pid, the worker checks that its parent is
    still that process and exits at once if not (seen: a worker outliving a SIGKILL of the sweep by
    minutes, holding the sweep's output pipes open)."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        except OSError:  # no libc.so.6 (a musl system): the interrupt handling below still applies
            pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


@contextmanager
def process_pool(workers: int) -> Iterator:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes that die with this one: left
    normally it is shut down as usual; left by an exception (an interrupt) it cancels what is
    pending and terminates the workers at once."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # "spawn": forking a process that already runs solver threads (gtsam's TBB, Clarabel) can
    # deadlock the children; fresh interpreters cost a second of imports each.
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=die_with_parent,
                               initargs=(os.getpid(),))
    try:
        yield pool
    except BaseException:
        processes = list(getattr(pool, "_processes", {}).values())  # the executor keeps no public handle on them
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=5)
        raise
    else:
        pool.shutdown(wait=True)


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
    with process_pool(min(workers, len(chunks))) as pool:
        return list(pool.map(func, chunks))


def check_dask_address(address) -> str:
    """``address`` when it is 'local' or reads as a Dask scheduler address (``tcp://host:8786``,
    ``host:8786``), else one line naming ``--dask``; nothing is contacted."""
    if address == "local":
        return address
    if not isinstance(address, str) or not address.strip():
        raise InputError(f"--dask {address!r}: give a scheduler address such as tcp://host:8786, or 'local' for a local cluster")
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError:
        raise InputError("--dask needs the 'distributed' package; pip install 'fglocal[dask]'") from None
    try:
        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise InputError(f"--dask {address[:60]!r} is not a scheduler address ({exc}); give tcp://host:8786, or 'local' for a local cluster") from None
    return address


def _map_dask(func: Callable, chunks: Sequence, workers: int, address: str) -> list:
    with dask_client(address, workers) as client:
        return client.gather(client.map(func, list(chunks), pure=False))


@contextmanager
def dask_client(address: str, workers: int, timeout_s: float = 20.0) -> Iterator:
    """A ``distributed.Client`` of the scheduler at ``address``, or of a LocalCluster of
    ``workers`` single-threaded processes started for this block ("local"), closed on leaving it.

    Interrupted (Ctrl-C, SIGTERM), the cluster is shut down without Dask's log lines and
    tracebacks (a LocalCluster interrupted while starting would otherwise fail its atexit close
    with ``AssertionError: Status.init``), so the command prints its one line."""
    check_dask_address(address)
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--dask needs the 'distributed' package; pip install 'fglocal[dask]'") from None
    cluster = client = None
    interrupted = False
    quiet = _QuietDask()  # Dask's INFO lines (a stream closing as workers stop) are not the command's output
    try:
        quiet.enter()
        if address == "local":  # dashboard ":0": a free port (None still binds 8787, and warns on stderr when another cluster holds it)
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL)
            client = Client(cluster)
        else:
            try:
                client = Client(address, timeout=f"{timeout_s:g}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--dask {address}: cannot reach the Dask scheduler ({exc}); check the address or use --dask local") from None
        yield client
    except BaseException as exc:
        interrupted = not isinstance(exc, Exception)
        if interrupted:
            _silence_dask()
        raise
    finally:
        for part in (client, cluster):
            if part is None:
                continue
            try:
                part.close()
            except Exception:  # noqa: BLE001 - a shutdown error must not replace the interrupt or the result
                if not interrupted:
                    raise
        if interrupted:
            _forget_unstarted_clusters()
        quiet.exit()


class _QuietDask:
    """Dask's loggers at ERROR while a client is open, in this process and in the workers it spawns
    (``DASK_LOGGING__DISTRIBUTED``, read when a worker imports distributed); restored on leaving."""

    def enter(self) -> None:
        self.logger = logging.getLogger("distributed")
        self.level = self.logger.level
        self.env = os.environ.get("DASK_LOGGING__DISTRIBUTED")
        os.environ["DASK_LOGGING__DISTRIBUTED"] = "error"
        if self.logger.getEffectiveLevel() < logging.ERROR:
            self.logger.setLevel(logging.ERROR)

    def exit(self) -> None:
        if not hasattr(self, "logger"):
            return
        self.logger.setLevel(self.level)
        if self.env is None:
            os.environ.pop("DASK_LOGGING__DISTRIBUTED", None)
        else:
            os.environ["DASK_LOGGING__DISTRIBUTED"] = self.env


def _silence_dask() -> None:
    """Mute Dask's and asyncio's loggers for the rest of the run (it is ending on an interrupt)."""
    import logging

    names = [name for name in logging.root.manager.loggerDict if name.split(".")[0] in ("distributed", "asyncio", "tornado")]
    for name in names + ["distributed", "asyncio", "tornado"]:
        logging.getLogger(name).disabled = True


def _forget_unstarted_clusters() -> None:
    """Clusters whose start was interrupted (status init): close them now, quietly, and keep
    Dask's atexit hook from closing them again (it asserts on that status)."""
    try:
        from distributed.core import Status
        from distributed.deploy.spec import SpecCluster
    except ImportError:
        return
    for cluster in list(SpecCluster._instances):
        if getattr(cluster, "status", Status.closed) != Status.closed:
            try:
                cluster.close(timeout=10)
            except BaseException:  # noqa: BLE001 - best effort: the workers die with this process anyway
                pass
            cluster.shutdown_on_close = False
