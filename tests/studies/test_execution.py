"""Where tasks run (:mod:`studies.execution`): a scheduler address that is not a Dask scheduler
is refused in one line and within seconds, never a hang or a traceback."""

from __future__ import annotations

import os
import socket
import sys
import threading
from collections.abc import Iterator

import pytest

from studies import execution
from studies.execution import open_executor


def _server(greeting: bytes | None) -> Iterator[str]:
    """A loopback TCP server that accepts and sends ``greeting`` (None: says nothing, as an
    HTTP server waiting for a request)."""
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    stop = threading.Event()
    held = []

    def serve() -> None:
        listener.settimeout(0.1)
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            held.append(conn)
            if greeting is not None:
                conn.sendall(greeting)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{port}"
    finally:
        stop.set()
        thread.join()
        for conn in held:
            conn.close()
        listener.close()


@pytest.fixture
def silent_server(monkeypatch):
    monkeypatch.setattr(execution, "CONNECT_WAIT_S", 0.5)
    yield from _server(None)


@pytest.fixture
def garbage_server():
    yield from _server(b"HTTP/1.0 400 Bad request\r\n\r\n")


def test_a_refused_address_is_refused_at_once():
    # Before the probe, Dask's client retried the refused connection for its 20 s timeout.
    with pytest.raises(ValueError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0"
                                         r"\.1:9: connection refused"):
        open_executor(1, "tcp://127.0.0.1:9")


def test_a_server_that_never_speaks_is_not_waited_for(silent_server):
    # Dask's client waits for the handshake forever; the probe for CONNECT_WAIT_S.
    with pytest.raises(ValueError, match=r"does not answer as a Dask scheduler \(no handshake "
                                         r"within 0\.5 s\)"):
        open_executor(1, silent_server)


def test_a_server_that_greets_with_other_bytes_is_not_a_scheduler(garbage_server):
    with pytest.raises(ValueError, match="is not a Dask scheduler"):
        open_executor(1, garbage_server)


def test_a_cluster_that_loses_every_worker_is_given_up_in_one_line(monkeypatch):
    # Issue 22 item 11: with its workers gone a campaign waited on its futures forever, its
    # progress bar frozen at 62 %.
    import logging
    import time

    from distributed import LocalCluster

    monkeypatch.setattr(execution, "WORKER_WAIT_S", 1.0)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL) as cluster:
        executor = open_executor(scheduler=cluster.scheduler_address)
        executor.submit("slow", time.sleep, 60)
        cluster.scale(0)
        with pytest.raises(ValueError, match=r"no live Dask worker for 1 s on dask scheduler "
                                             r"tcp://127\.0\.0\.1:\d+: the tasks finished so far "
                                             r"are kept; run the same command again"):
            list(executor.completed())
        executor.close()


def test_a_cluster_starts_queued_tasks_of_higher_priority_first():
    # Issue 20: a study's slow (stepwise) runs and its figures are given priority so that
    # the workers end together; the executor must hand the priority to Dask.
    import logging
    import time

    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL) as cluster:
        executor = open_executor(scheduler=cluster.scheduler_address)
        executor.submit("busy", time.sleep, 0.5)  # holds the one worker while the rest queue
        for i in range(4):
            executor.submit(f"low-{i}", time.sleep, 0.01)
        executor.submit("high", time.sleep, 0.01, priority=10)
        order = [key for key, _ in executor.completed()]
        executor.close()
    assert order.index("high") < order.index("low-3")
    assert order.index("high") <= 2  # after "busy" and at most one task already handed over


def test_a_prepared_cluster_starts_in_the_background_and_runs_the_tasks_given_later(
        monkeypatch):
    # Issue 20: the demo flies ch6-case2 in this process while the workers start.
    import operator

    # An earlier cluster of this process (Dask copies its workers' settings into os.environ)
    # must not stand in for the user's environment.
    for name in execution.MALLOC_ENVIRON:
        monkeypatch.delenv(name, raising=False)
    executor = open_executor(2, tag="prepared")
    executor.prepare()
    executor.prepare()  # once only
    assert not executor.in_process and executor.local
    try:
        first = executor.submit("a", operator.add, 1, 2)  # waits for the start
        executor.submit("b", operator.mul, first, 10)
        for name in execution.MALLOC_ENVIRON:  # read in a worker
            executor.submit(name, os.getenv, name)
        done = dict(executor.completed())
        assert {key: done[key] for key in ("a", "b")} == {"a": 3, "b": 30}
        # The workers' allocator keeps freed time series (not Dask's trimming default).
        assert {name: done[name] for name in execution.MALLOC_ENVIRON} == \
            execution.MALLOC_ENVIRON
        assert executor.workers == 2
    finally:
        executor.close()


def test_a_prepared_cluster_that_is_never_used_is_stopped_on_close():
    executor = open_executor(2, tag="unused")
    executor.prepare()
    executor.close()
    assert executor._client is None and executor._cluster is None
    with open_executor(1) as here:
        here.prepare()  # nothing to start in this process
        assert here.in_process


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_keep_freed_memory_sets_the_allocator_of_this_process_on_glibc(monkeypatch):
    assert execution.keep_freed_memory()
    # A setting the user made in the environment is theirs: not overridden, still True.
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert execution.keep_freed_memory()


def test_keep_freed_memory_is_false_without_mallopt(monkeypatch):
    class NoMallopt:
        def __init__(self, name: object) -> None:
            pass

    monkeypatch.setattr(execution.ctypes, "CDLL", NoMallopt)
    assert execution.keep_freed_memory() is False
