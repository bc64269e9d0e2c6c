"""Where the studies' runs and the campaigns' chunks are flown: this process, a Dask
``LocalCluster`` on this machine, or an existing Dask cluster by its scheduler's address.

One layer for both (:func:`open_executor`): a task is a module-level function fed plain data
(Dask ships it and its arguments by pickle, so a cluster given by address must be a trusted
one); :meth:`Executor.submit` queues it under a key and :meth:`Executor.completed` yields the
tasks as they finish, including those submitted while it runs, so that a task can be fed the
handles of earlier ones (a study's figures of a scenario, once its runs are flown). The
process that submits writes every file: workers return data, so a cluster on other machines
needs no shared file system.

- ``workers=1`` and no address: the calling process runs each task when
  :meth:`Executor.completed` reaches it, in submission order (nothing to start).
- ``workers=N``: a :class:`distributed.LocalCluster` of N processes, one thread each, listening
  on 127.0.0.1 only, with no dashboard unless asked, started when the first task is submitted
  (an executor that is never given a task costs nothing), or in a background thread by
  :meth:`Executor.prepare` for a caller that has other work first. Starting it costs about 1.5 s on
  this kind of machine (the workers import the toolkit).
- ``scheduler="tcp://HOST:PORT"``: the cluster behind that scheduler.
"""

from __future__ import annotations

import ctypes
import logging
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, TypeVar

from tqdm import tqdm

__all__ = ["MALLOC_ENVIRON", "WORKER_WAIT_S", "Executor", "keep_freed_memory", "open_executor",
           "side_by_side", "usable_cores"]

T = TypeVar("T")

#: How long a cluster given by address may take to show a worker, and how long a running
#: cluster may have none before the tasks still pending are given up, s.
WORKER_WAIT_S = 60.0
#: How often pending tasks are polled, s.
_POLL_S = 0.02


#: glibc's allocator settings of the processes that fly: blocks up to 32 MiB from the heap
#: and up to 256 MiB of freed heap kept. A flight allocates and frees its time series (a few
#: MiB per array) once per run; with glibc's defaults in a Dask worker (whose nanny sets
#: ``MALLOC_TRIM_THRESHOLD_=65536``, which also fixes the mmap threshold at 128 KiB) each of
#: them was a fresh mapping, zeroed page by page by the kernel: 12,000 page faults per 30 s
#: flight, a fifth of a campaign's CPU time in the kernel (6.6 of 29.7 CPU-s for 200 flights on
#: 2 workers). With these, 250 per flight. Set by :func:`keep_freed_memory` in this process and
#: in the environment of a local cluster's workers; a variable already in the environment is
#: left as the user set it.
MALLOC_ENVIRON: dict[str, str] = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20),
                                  "MALLOC_TRIM_THRESHOLD_": str(256 << 20)}
#: ``mallopt`` parameters of :data:`MALLOC_ENVIRON` (glibc's ``malloc.h``).
_MALLOPT = {"MALLOC_TRIM_THRESHOLD_": -1, "MALLOC_MMAP_THRESHOLD_": -3}


def keep_freed_memory() -> bool:
    """Apply :data:`MALLOC_ENVIRON` to this process's C allocator (glibc's ``mallopt``), each
    setting unless the environment sets it already (glibc read that at start).

    The command line calls it once; the library does not (a program that imports it keeps its
    own allocator settings).

    Returns
    -------
    bool
        False where the C library has no ``mallopt`` (not glibc) or refused a setting.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    applied = True
    for name, value in MALLOC_ENVIRON.items():
        if name not in os.environ:
            applied = bool(mallopt(_MALLOPT[name], int(value))) and applied
    return applied


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def side_by_side(calls: Sequence[Callable[[], T]], *, desc: str, unit: str,
                 progress: bool = True, postfix: Callable[[list[T]], str] | None = None
                 ) -> list[T]:
    """Run ``calls`` in threads of this process, as many as the usable cores, with a
    progress bar; return their results in the order they finished (a call's exception is
    raised here). For work that waits on subprocesses (the C compiler): the cores compile
    while the Python parts take turns."""
    done: list[T] = []
    if not calls:
        return done
    with tqdm(total=len(calls), desc=desc, unit=unit, disable=not progress) as bar, \
            ThreadPoolExecutor(max_workers=min(usable_cores(), len(calls))) as pool:
        for future in as_completed([pool.submit(call) for call in calls]):
            done.append(future.result())
            if postfix is not None:
                bar.set_postfix_str(postfix(done))
            bar.update()
    return done


@dataclass
class _Pending:
    """A task of the in-process executor: run when :meth:`Executor.completed` reaches it."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    value: Any = None
    done: bool = False


def _resolve(value: Any) -> Any:
    """``value`` with the in-process handles in it (at the top or in a list or tuple) replaced
    by their results, as Dask does with futures."""
    if isinstance(value, _Pending):
        if not value.done:
            raise RuntimeError(f"task {value.key} is used before it ran")
        return value.value
    if isinstance(value, list | tuple):
        return type(value)(_resolve(v) for v in value)
    return value


@dataclass
class Executor:
    """Runs tasks here or on a Dask cluster (made by :func:`open_executor`).

    Attributes
    ----------
    description
        Where the tasks run, for records and messages (``"in-process"``, ``"dask
        LocalCluster, 2 worker processes on 127.0.0.1"``, ``"dask scheduler tcp://..."``).
    workers
        Workers seen (at the start, and at the end for a cluster by address).
    """

    description: str
    workers: int
    _client: Any = None
    _cluster: Any = None
    _start: Callable[[], tuple[Any, Any]] | None = None
    _tag: str = ""
    _queue: deque = field(default_factory=deque)
    _keys: dict = field(default_factory=dict)
    _ac: Any = None
    _starting: tuple[threading.Thread, dict[str, Any]] | None = None

    @property
    def local(self) -> bool:
        """Whether the tasks run on this machine (in this process or a local cluster), not
        on a cluster given by address."""
        return self._cluster is not None or self._start is not None or self._client is None

    @property
    def in_process(self) -> bool:
        """Whether the tasks run in this process."""
        return self._client is None and self._start is None

    def submit(self, key: str, fn: Callable[..., Any], *args: Any, priority: int = 0) -> Any:
        """Queue ``fn(*args)`` under ``key`` (unique among this executor's tasks); return its
        handle, which may be passed (alone or in a list or tuple) to a later task in place of
        its result. The first task starts a local cluster.

        On a cluster, queued tasks of higher ``priority`` start first (Dask's ``priority``);
        in this process tasks run in the order submitted (one after another, so the order
        changes no wall time)."""
        if self._start is not None:
            self._started()
        if self._client is None:
            task = _Pending(key, fn, args)
            self._queue.append(task)
            return task
        future = self._client.submit(fn, *args, key=f"rotorftc-{self._tag}-{key}", pure=False,
                                     retries=1, priority=priority)
        self._keys[future] = key
        if self._ac is None:
            from distributed import as_completed

            self._ac = as_completed()
        self._ac.add(future)
        return future

    def prepare(self) -> None:
        """Start the local cluster now, in a background thread, for a caller that knows tasks
        will come but has other work first (the demo flies a small study in this process
        while the workers start and import the toolkit); the first :meth:`submit` waits for
        it. Nothing for an executor without a cluster to start, or one started already."""
        if self._start is None or self._starting is not None:
            return
        start, box = self._start, {}

        def run() -> None:
            try:
                box["value"] = start()
            except BaseException as exc:  # re-raised by the first submit
                box["error"] = exc

        thread = threading.Thread(target=run, name="rotorftc-cluster-start", daemon=True)
        thread.start()
        self._starting = (thread, box)

    def _started(self) -> None:
        """Start the local cluster (or wait for :meth:`prepare`'s start) and count its
        workers."""
        if self._starting is not None:
            thread, box = self._starting
            thread.join()
            self._starting = None
            if "error" in box:
                self._start = None
                raise box["error"]
            self._client, self._cluster = box["value"]
        else:
            assert self._start is not None
            self._client, self._cluster = self._start()
        self._start = None
        self.workers = len(self._client.scheduler_info().get("workers", {}))

    def completed(self) -> Iterator[tuple[str, Any]]:
        """``(key, result)`` of each task as it finishes, until none is left (tasks submitted
        meanwhile included). A task's exception is raised here.

        Raises
        ------
        ValueError
            If the cluster has had no live worker for :data:`WORKER_WAIT_S` while tasks are
            pending (the results already yielded stand; a rerun resumes).
        """
        if self._client is None:
            while self._queue:
                task = self._queue.popleft()
                task.value = task.fn(*_resolve(task.args))
                task.done = True
                yield task.key, task.value
            return
        # Polled rather than blocking on the next future: a cluster that has lost every
        # worker would otherwise wait forever, silently (issue 22: a campaign froze at 62 %).
        lost_since, checked = None, time.monotonic()
        while self._keys:  # every future submitted is in _keys and in _ac
            if self._ac.has_ready():
                future = next(self._ac)
                yield self._keys.pop(future), future.result()
                continue
            time.sleep(_POLL_S)
            now = time.monotonic()
            if now - checked < 1.0:
                continue
            checked = now
            if self._live_workers():
                lost_since = None
            elif lost_since is None:
                lost_since = now
            elif now - lost_since > WORKER_WAIT_S:
                raise ValueError(f"no live Dask worker for {WORKER_WAIT_S:g} s on "
                                 f"{self.description}: the tasks finished so far are kept; "
                                 f"run the same command again to resume")

    def _live_workers(self) -> int:
        """Workers the scheduler counts (its totals only, not every worker's details; 0 when
        the scheduler cannot be asked, which is as lost)."""
        try:
            try:
                info = self._client.scheduler_info(n_workers=0)
            except TypeError:  # distributed before scheduler_info(n_workers=...)
                info = self._client.scheduler_info()
        except Exception:
            return 0
        return int(info.get("n_workers", len(info.get("workers", {}))))

    def release(self, handle: Any) -> None:
        """Forget a task's result (a cluster may free its memory)."""
        if self._client is not None:
            handle.release()
        else:
            handle.value = None

    def close(self) -> None:
        """Stop what was started (the local cluster); leave a cluster by address running."""
        self._queue.clear()
        if self._starting is not None:  # prepared, never used: stop what it started
            try:
                self._started()
            except Exception:  # it failed to start: nothing to stop
                pass
        self._start = None
        if self._client is None:
            return
        try:
            self.workers = max(self.workers, len(self._client.scheduler_info().get("workers",
                                                                                  {})))
        except Exception:  # the count is a record; closing must go on
            pass
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: How long the scheduler's address may take to accept a connection and greet, s.
CONNECT_WAIT_S = 5.0


def _probe(scheduler: str) -> None:
    """Fail at once, in one line, when nothing listens at a ``tcp://HOST:PORT`` address or
    what listens is not a Dask server.

    Dask's client would retry a refused connection for its whole timeout, wait forever on a
    server that never speaks (an HTTP server waits for a request), and read a stranger's
    bytes as a frame length (an allocation of exabytes). A Dask server greets first: its
    handshake, an 8-byte little-endian length and a short message.
    """
    address = scheduler.removeprefix("tcp://")
    host, sep, port = address.rpartition(":")
    if not (scheduler.startswith("tcp://") and sep and port.isdigit()):
        return  # another transport (tls://, inproc://, ...): Dask's own checks
    try:
        with socket.create_connection((host.strip("[]"), int(port)),
                                      timeout=CONNECT_WAIT_S) as sock:
            greeting = b""
            while len(greeting) < 8:
                chunk = sock.recv(8 - len(greeting))
                if not chunk:
                    break
                greeting += chunk
    except TimeoutError:
        raise ValueError(f"the server at {scheduler} does not answer as a Dask scheduler "
                         f"(no handshake within {CONNECT_WAIT_S:g} s)") from None
    except OSError as exc:
        reason = (exc.strerror or type(exc).__name__).lower()
        raise ValueError(f"cannot reach the Dask scheduler at {scheduler}: {reason}") from None
    length = int.from_bytes(greeting, "little") if len(greeting) == 8 else 0
    if not 0 < length <= 1 << 20:
        raise ValueError(f"the server at {scheduler} is not a Dask scheduler (its first bytes "
                         "are not a Dask handshake)")


def open_executor(workers: int = 1, scheduler: str | None = None, *, dashboard: bool = False,
                  tag: str = "") -> Executor:
    """Where to run tasks: this process (``workers=1``), a local cluster of ``workers``
    processes, or the cluster of ``scheduler``.

    Parameters
    ----------
    workers
        Local worker processes; ignored with ``scheduler``.
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    dashboard
        Start the local cluster's dashboard (127.0.0.1:8787).
    tag
        Part of every task key on the cluster: a task resubmitted under the same tag and key
        is the same task (a campaign's chunk on a shared cluster).

    Raises
    ------
    ValueError
        For ``workers < 1``, an unreachable scheduler or one without workers (within
        :data:`WORKER_WAIT_S`).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if scheduler is None and workers == 1:
        return Executor(description="in-process", workers=1)
    if scheduler is None:
        def start() -> tuple[Any, Any]:
            # Imported here: distributed takes about a second to import, which a study that
            # never starts its cluster should not pay.
            import dask
            from distributed import Client, LocalCluster

            # The scheduler serves HTTP (health routes) even without a dashboard, on 8787
            # unless told: a free loopback port instead, so a second cluster does not warn.
            http = "127.0.0.1:8787" if dashboard else "127.0.0.1:0"
            # Logs silenced: a task's error is raised here and reported as one line, and
            # closing after Ctrl-C (workers' connections cut) is not an error to print.
            # The workers' allocator settings must be in their environment at start.
            environ = {**dask.config.get("distributed.nanny.pre-spawn-environ"),
                       **MALLOC_ENVIRON}
            with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, host="127.0.0.1",
                                       dashboard_address=http, silence_logs=logging.CRITICAL)
            return Client(cluster), cluster

        description = f"dask LocalCluster, {workers} worker processes on 127.0.0.1"
        if dashboard:
            description += ", dashboard on 127.0.0.1:8787"
        return Executor(description=description, workers=0, _start=start, _tag=tag)
    _probe(scheduler)
    from distributed import Client

    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    except Exception as exc:  # e.g. a MemoryError from a stranger's bytes read as a length
        raise ValueError(f"cannot connect to the Dask scheduler at {scheduler}: "
                         f"{type(exc).__name__}: {exc}") from None
    description = f"dask scheduler {scheduler}"
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        client.close()
        raise ValueError(f"the Dask scheduler at {scheduler} has no workers (none joined "
                         f"within {WORKER_WAIT_S:g} s)") from None
    seen = len(client.scheduler_info().get("workers", {}))
    return Executor(description=description, workers=seen, _client=client, _tag=tag)
