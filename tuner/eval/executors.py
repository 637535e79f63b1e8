"""Where runs execute: one executor interface, two engines.

An executor maps a task function over independent tasks and yields each
``(task, result)`` pair as it completes, every task exactly once::

    for task, result in executor.map_unordered(run, tasks, shared=payload, setup=setup):
        ...

``shared`` is shipped to each worker once (the scenarios and settings of a
benchmark, the die maps of a wafer campaign); ``setup(shared)`` turns it into the
worker's state once per worker, and ``run(state, task)`` does one task. Both
must be module-level functions (they are pickled by reference and imported on
the worker). A task is the unit of parallelism: a benchmark task is one aligner
x scenario x seed; a wafer task is a whole wafer, sequential inside (each die's
hint comes from the dies before it), so wafers run in parallel with each other.
A self-contained task function ``fn(task)`` (such as ``run_wafer(spec)``) goes
through :meth:`Executor.map_tasks`.

* :class:`LocalExecutor` (the default): a spawn-context process pool on this
  machine, one torch/BLAS thread per worker; ``jobs=1`` runs in-process.
* :class:`DaskExecutor`: a Dask distributed cluster (``tcp://HOST:8786``; the
  optional extra ``aligntune[cluster]``, imported only when used). ``shared`` is
  scattered to every worker once (``broadcast=True``); a worker that dies
  mid-run has its tasks resubmitted by the scheduler, and results are deduped by
  task key, so nothing is lost or duplicated.
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
import uuid
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Hashable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlsplit

from tuner.errors import ClusterError

T = TypeVar("T")
R = TypeVar("R")
TaskFn = Callable[[Any, Any], Any]  # (worker state, task) -> result
SetupFn = Callable[[Any], Any]  # shared -> worker state
KeyFn = Callable[[Any], Hashable]  # task -> its identity
FirstFn = Callable[[Any], bool]  # task -> start it first?

#: Seconds to wait for a scheduler (and for its first worker) before giving up.
CONNECT_TIMEOUT_S = 10.0

logger = logging.getLogger(__name__)


def keep(shared: Any) -> Any:
    """The default ``setup``: the worker's state is the shipped object itself."""
    return shared


def limit_threads() -> None:
    """One torch and one BLAS thread in this process (each worker is one core)."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(limits=1)


class Executor(ABC):
    """Runs independent tasks and yields ``(task, result)`` as each completes."""

    def map_unordered(
        self,
        run: Callable[[Any, T], R],
        tasks: Sequence[T],
        *,
        shared: Any,
        setup: Callable[[Any], Any] = keep,
        key: Callable[[T], Hashable] = repr,
        first: Callable[[T], bool] | None = None,
    ) -> Iterator[tuple[T, R]]:
        """Run ``run(state, task)`` for every task, ``state = setup(shared)`` once per worker.

        Args:
            run: module-level task function.
            tasks: the tasks; each ``key(task)`` must be unique.
            shared: shipped to each worker once.
            setup: module-level; makes a worker's state from ``shared``.
            key: a task's identity (results are deduped by it).
            first: tasks for which it is true are started first (the long ones,
                so that all workers stay busy to the end).

        Returns:
            An iterator of ``(task, result)`` in completion order, each task once.

        Raises:
            ValueError: two tasks share a key.
        """
        _check_unique(tasks, key)
        return unique_by_key(self._run(run, tasks, shared, setup, key, first), key)

    def map_tasks(
        self, fn: Callable[[T], R], tasks: Sequence[T], *, key: Callable[[T], Hashable] = repr,
        first: Callable[[T], bool] | None = None,
    ) -> Iterator[tuple[T, R]]:
        """:meth:`map_unordered` for self-contained tasks, ``fn(task)`` (no shared state).

        For instance ``map_tasks(run_wafer, specs, key=lambda spec: spec.wafer)``:
        one task per wafer, each sequential inside.
        """
        return self.map_unordered(_call_plain, tasks, shared=fn, key=key, first=first)

    @abstractmethod
    def _run(
        self, run: TaskFn, tasks: Sequence[Any], shared: Any, setup: SetupFn, key: KeyFn,
        first: FirstFn | None,
    ) -> Iterator[tuple[Any, Any]]:
        """The engine's part of :meth:`map_unordered` (keys already checked unique)."""

    # A no-op by default on purpose: engines without resources need not override it.
    def close(self) -> None:  # noqa: B027
        """Release the workers or the connection (a no-op by default)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _call_plain(fn: Callable[[T], R], task: T) -> R:
    """``run`` of :meth:`Executor.map_tasks`: the shipped state is the task function."""
    return fn(task)


def _ordered(tasks: Sequence[T], first: Callable[[T], bool] | None) -> list[T]:
    """``tasks`` with the ``first`` ones ahead, each group in its given order."""
    if first is None:
        return list(tasks)
    return sorted(tasks, key=lambda task: not first(task))


def _check_unique(tasks: Sequence[T], key: Callable[[T], Hashable]) -> None:
    counts = Counter(key(task) for task in tasks)
    for dupe in (k for k, n in counts.items() if n > 1):
        raise ValueError(f"task keys must be unique, but {dupe!r} occurs more than once")


def unique_by_key(
    pairs: Iterator[tuple[T, R]], key: Callable[[T], Hashable]
) -> Iterator[tuple[T, R]]:
    """``pairs`` with any repeat of an already-seen task key dropped."""
    seen: set[Hashable] = set()
    for task, result in pairs:
        k = key(task)
        if k not in seen:
            seen.add(k)
            yield task, result


# --- the local process pool -----------------------------------------------------

_LOCAL_STATE: dict[str, Any] = {}


def _init_local(setup: SetupFn, shared: Any, parent_pid: int | None = None,
                log_level: str | None = None) -> None:
    from tuner.eval.lifeline import die_with_parent
    from tuner.logs import inherit_logging

    die_with_parent(parent_pid)
    inherit_logging(log_level)  # the parent's --log-level
    limit_threads()
    _LOCAL_STATE["state"] = setup(shared)


def _call_local(run: TaskFn, task: Any) -> Any:
    return run(_LOCAL_STATE["state"], task)


class LocalExecutor(Executor):
    """A process pool on this machine (spawn context; ``jobs <= 1``: in-process).

    Args:
        jobs: worker processes.
    """

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = jobs

    def _run(
        self, run: TaskFn, tasks: Sequence[Any], shared: Any, setup: SetupFn, key: KeyFn,
        first: FirstFn | None,
    ) -> Iterator[tuple[Any, Any]]:
        if self.jobs <= 1:  # in-process, in the given order (tests, the tuner's inner loop)
            import torch

            torch.set_num_threads(1)
            state = setup(shared)
            for task in tasks:
                yield task, run(state, task)
            return
        logger.info("%d tasks on %d local worker processes", len(tasks), self.jobs)
        from tuner.logs import inherited_level

        spawn = get_context("spawn")
        with ProcessPoolExecutor(self.jobs, spawn, _init_local,
                                 (setup, shared, os.getpid(), inherited_level())) as pool:
            futures = {pool.submit(_call_local, run, task): task for task in _ordered(tasks, first)}
            for future in as_completed(futures):
                yield futures[future], future.result()


# --- Dask distributed -----------------------------------------------------------

#: Worker states by run token, oldest first (a few runs may share a worker).
_DASK_STATES: dict[str, Any] = {}
_DASK_STATES_KEPT = 4
_DASK_LOCK = threading.Lock()


def _call_dask(run: TaskFn, setup: SetupFn, token: str, fingerprint: str, shared: Any,
               task: Any) -> Any:
    """On a worker: make this run's state once (``token``), then run one task."""
    with _DASK_LOCK:
        if token not in _DASK_STATES:
            mine = code_fingerprint()
            if mine != fingerprint:
                raise ClusterError(
                    f"worker code {mine} differs from the client's {fingerprint}; "
                    "expected the same aligntune version on every worker"
                )
            limit_threads()
            while len(_DASK_STATES) >= _DASK_STATES_KEPT:  # the oldest runs' are garbage
                _DASK_STATES.pop(next(iter(_DASK_STATES)))
            _DASK_STATES[token] = setup(shared)
        state = _DASK_STATES[token]
    return run(state, task)


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A short hash of this install's ``algorithms``, ``search_spaces`` and ``tuner`` sources."""
    import algorithms
    import search_spaces
    import tuner

    digest = hashlib.sha256()
    for package in (algorithms, search_spaces, tuner):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            digest.update(path.relative_to(root.parent).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


class DaskExecutor(Executor):
    """Tasks on a Dask distributed cluster.

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``.
        connect_timeout_s: how long to wait for the scheduler and a first worker
            (default :data:`CONNECT_TIMEOUT_S`).

    Raises:
        ClusterError: (from :meth:`connect`) the extra is not installed, the
            scheduler is unreachable, it has no workers, or a worker runs other code.
    """

    def __init__(self, address: str, connect_timeout_s: float | None = None) -> None:
        self.address = address
        self.connect_timeout_s = (
            CONNECT_TIMEOUT_S if connect_timeout_s is None else connect_timeout_s
        )
        self._client: Any = None

    def connect(self) -> DaskExecutor:
        """Connect (once) and check the workers run this code; fails fast."""
        if self._client is not None:
            return self
        check_scheduler_address(self.address)
        try:
            from distributed import Client
        except ImportError:
            raise ClusterError(
                f"--scheduler {self.address!r} needs Dask: pip install 'aligntune[cluster]'"
            ) from None
        try:
            client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ClusterError(
                f"cannot reach the Dask scheduler at {self.address!r} ({reason}); "
                "expected a running `dask scheduler` at that address"
            ) from None
        logger.info("connected to the Dask scheduler at %s", self.address)
        try:
            client.wait_for_workers(1, timeout=self.connect_timeout_s)
            fingerprints = client.run(code_fingerprint)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise ClusterError(
                f"the Dask scheduler at {self.address!r} has no workers after "
                f"{self.connect_timeout_s:g} s ({type(exc).__name__}); expected "
                f"`dask worker {self.address} --nthreads 1` on each machine"
            ) from None
        except Exception as exc:  # noqa: BLE001 - a worker without aligntune
            client.close()
            raise ClusterError(
                f"a worker of {self.address!r} cannot run aligntune ({type(exc).__name__}: "
                f"{exc}); expected aligntune installed on every worker"
            ) from None
        other = {w: f for w, f in fingerprints.items() if f != code_fingerprint()}
        if other:
            client.close()
            worker, theirs = next(iter(other.items()))
            raise ClusterError(
                f"worker {worker} of {self.address!r} runs aligntune code {theirs}, this "
                f"machine {code_fingerprint()}; expected the same version on every worker"
            )
        self._client = client
        return self

    @property
    def client(self) -> Any:
        """The connected ``distributed.Client``."""
        return self.connect()._client

    def n_workers(self) -> int:
        """Workers the scheduler knows now."""
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def _run(
        self, run: TaskFn, tasks: Sequence[Any], shared: Any, setup: SetupFn, key: KeyFn,
        first: FirstFn | None,
    ) -> Iterator[tuple[Any, Any]]:
        from distributed import as_completed as dask_as_completed

        client = self.client
        token = uuid.uuid4().hex  # per run: keys never collide with another client's
        shared_future = client.scatter(shared, broadcast=True, hash=False)
        ordered = _ordered(tasks, first)
        n_first = sum(1 for task in ordered if first is not None and first(task))
        by_key: dict[str, T] = {}
        futures = []
        for group, priority in ((ordered[:n_first], 1), (ordered[n_first:], 0)):
            if not group:
                continue
            keys = [f"aligntune-{token}-{_key_text(key(task))}" for task in group]
            by_key.update(zip(keys, group))
            n = len(group)
            futures += client.map(
                _call_dask, [run] * n, [setup] * n, [token] * n, [code_fingerprint()] * n,
                [shared_future] * n, group, key=keys, priority=priority, pure=False,
            )
        try:
            done = dask_as_completed(futures, loop=client.loop, with_results=True,
                                     raise_errors=False)
            for future, value in done:
                yield by_key[future.key], _result(future, value)
        finally:
            client.cancel(futures)
            client.cancel(shared_future)

    def __enter__(self) -> DaskExecutor:
        return self.connect()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None


#: Transports a scheduler listens on.
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_scheduler_address(address: str) -> None:
    """Raise :class:`ClusterError` unless ``address`` reads ``SCHEME://HOST:PORT``."""
    try:
        parts = urlsplit(address)
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in SCHEDULER_SCHEMES or not parts.hostname or port is None:
        raise ClusterError(
            f"scheduler address {address!r} is not SCHEME://HOST:PORT; expected e.g. "
            f"tcp://10.0.0.5:8786 (schemes: {', '.join(SCHEDULER_SCHEMES)})"
        )


def _key_text(task_key: Hashable) -> str:
    text = task_key if isinstance(task_key, str) else repr(task_key)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _result(future: Any, value: Any) -> Any:
    """``value``, or the task's error raised (a worker lost too often: a ClusterError)."""
    if future.status == "finished":
        return value
    if future.status == "cancelled":
        raise ClusterError(f"task {future.key} was cancelled on the cluster")
    exc = future.exception()
    if type(exc).__name__ == "KilledWorker":
        raise ClusterError(f"task {future.key} killed its workers repeatedly: {exc}") from None
    raise exc


def open_executor(jobs: int = 1, scheduler: str | None = None) -> Executor:
    """A connected :class:`DaskExecutor` for ``scheduler``, else a :class:`LocalExecutor`."""
    if scheduler:
        return DaskExecutor(scheduler).connect()
    return LocalExecutor(jobs)


def default_jobs() -> int:
    """All cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
