"""The service's solve pool: solver worker processes, their lanes and queue, and short
tasks run inline.

:class:`SolvePool` runs ``solver.methods.solve`` and the planner in worker
processes so that a solve or plan that overruns its timeout is stopped for
real (its process is killed and replaced) instead of burning a core after the
client got its 504; it queues a bounded number of tasks and refuses the rest at
once (a 429), and its callers wait on futures, not on threads. A task its caller
knows to take milliseconds (the solve route's small affine solve,
:meth:`SolvePool.run_short_async`) runs in a thread of the server instead, without
the hop to a worker. Only task names (:data:`TASKS`) and their arguments cross the
pipe; a task's refusal or crash comes back as a reply (:func:`run_task`), turned into
its result or :class:`SolveFailedError` in one place (:func:`_payload_of`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
import queue
import threading
import time
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection
from typing import Any

import anyio.to_thread

from planner import check, plan
from solver.documents.observations import Observations
from solver.methods import solve


class SolveTimeoutError(RuntimeError):
    """The task did not finish within the configured timeout (its worker was killed)."""


class SolverBusyError(RuntimeError):
    """The solve queue is full (or a worker did not start): a 429 whose ``Retry-After``
    is ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class SolveFailedError(RuntimeError):
    """The task refused its input (``bad_input``; ``field`` names it when known) or
    crashed (``internal``)."""

    def __init__(self, kind: str, message: str, field_path: str | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.field = field_path


class RequestTooLargeError(Exception):
    """A request within the byte limit but over another (image points): a 413."""


Task = Callable[..., Any]
TASKS: dict[str, Task] = {"solve": solve, "plan": plan, "check": check}
"""What a worker may run, by name: a pool is given this table (the HTTP solve adds its
``solve_document``) and hands it to its workers when it starts them; only task names
and their arguments cross the pipe."""
Reply = tuple[str, Any, str | None]  # kind, result or message, field path


def run_task(function: Task, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Reply:
    """Run a task; refusals (``ValueError``: ObservationError, PlanError...) and crashes
    become replies, never exceptions."""
    try:
        return "ok", function(*args, **kwargs), None
    except RequestTooLargeError as exc:
        return "too_large", str(exc), None
    except KeyError as exc:
        return "bad_input", str(exc.args[0]) if exc.args else "unknown key", None
    except (ValueError, TypeError) as exc:
        # ObservationError and PlanError name the field and say why apart
        return "bad_input", str(getattr(exc, "reason", exc)), getattr(exc, "field", None)
    except Exception as exc:
        return "internal", f"{type(exc).__name__}: {exc}", None


WORKER_START_TIMEOUT_S = 120.0
"""How long a (re)started worker may take to import the solvers before it is given
up; not part of any task's timeout (a worker killed by a timeout must not make the
next task time out while its replacement imports numpy and scipy)."""


def _worker_main(conn: Connection, tasks: Mapping[str, Task]) -> None:
    """A worker process (its tasks' modules, the solvers, imported when ``tasks`` arrived):
    say so, answer (task, args, kwargs) messages."""
    conn.send(("ready", None, None))
    while True:
        try:
            task, args, kwargs = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(run_task(tasks[task], args, kwargs))


class _Worker:
    def __init__(self, ctx: Any, tasks: Mapping[str, Task]) -> None:
        self._ctx = ctx
        self._tasks = tasks
        self.process: Any = None
        self.conn: Connection | None = None
        self.ready = False

    def launch(self) -> None:
        """Start the process if it is not running (it then imports, and says it is ready)."""
        if self.process is None or not self.process.is_alive():
            parent, child = self._ctx.Pipe()
            self.process = self._ctx.Process(
                target=_worker_main, args=(child, self._tasks), daemon=True, name="motioncal-solver"
            )
            self.process.start()
            child.close()
            self.conn, self.ready = parent, False

    def ensure(self) -> Connection:
        """The connection to a running worker that has finished starting."""
        self.launch()
        assert self.conn is not None
        if not self.ready:
            if not self.conn.poll(WORKER_START_TIMEOUT_S) or self.conn.recv()[0] != "ready":
                self.kill()
                raise SolverBusyError("a solver worker did not start; retry later")
            self.ready = True
        return self.conn

    def kill(self) -> None:
        if self.process is not None and self.process.pid is not None:
            self.process.kill()
            self.process.join(timeout=5)
        if self.conn is not None:
            self.conn.close()
        self.process = self.conn = None


SOLVE_QUEUE_PER_WORKER = 4
"""Tasks admitted to wait per worker, beyond those running; past them a 429. An ``auto``
solve of a usual document takes ~0.6 s on one core (bench/service.py), so a task
admitted last waits about 2.5 s; a client told to retry later loses less than one that
waits in a long queue, and the service's memory stays bounded by the queue."""
RETRY_AFTER_BOUNDS_S = (1.0, 60.0)
"""The ``Retry-After`` given with a 429 (:meth:`SolvePool.retry_after_s`) stays within these."""


INLINE_SLOTS = 1
"""Short tasks (:meth:`SolvePool.run_short_async`) run at once in a thread of the server's
pool, at most this many at a time; more go to the workers, their queue and its 429, as
any task. One: inline tasks share the server's GIL with its event loop, so concurrent
clients must still reach the workers' cores (with 2 slots, 4 clients got 49 solves/s
against 86 for the workers alone, bench/service.py --echo at load 20)."""
INLINE_TIMEOUT_MIN_S = 1.0
"""Short tasks run inline only where the timeout is at least this: 100x the longest a
short task is let to take (the solve route's ``INLINE_BODY_BYTES``: ~10 ms), so that a
timeout no thread could enforce is never reached. A shorter timeout (a test's) sends
every task to the workers, which enforce it."""


class PoolTask:
    """One admitted task: what to run, and the future its caller waits on."""

    def __init__(self, task: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        self.task, self.args, self.kwargs = task, args, kwargs
        self.future: concurrent.futures.Future[Any] = concurrent.futures.Future()


def _payload_of(reply: Reply) -> Any:
    """The result of a :func:`run_task` reply, or its :class:`SolveFailedError`."""
    kind, payload, field_path = reply
    if kind != "ok":
        raise SolveFailedError(kind, payload, field_path)
    return payload


class SolvePool:
    """``workers`` processes that run solves and plans (``tasks``, by name) with a timeout;
    ``workers == 0`` runs them in one thread of this process, where a timeout cannot be
    enforced.

    A task is admitted (:meth:`submit`) while fewer than ``workers + queue_limit`` are
    in flight, else refused at once (:class:`SolverBusyError`: a 429, never a wait that
    holds a thread); one dispatcher thread per worker feeds it the queue. Callers wait
    on a future (:meth:`run_async` on the event loop, :meth:`run` in a thread), so a
    solve in flight holds no thread of the server's pool: cancel and health checks
    always find one.
    """

    def __init__(
        self,
        workers: int,
        timeout_s: float,
        tasks: Mapping[str, Task] | None = None,
        queue_limit: int | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.workers = workers
        self.tasks = dict(TASKS if tasks is None else tasks)
        lanes = max(1, workers)
        self.capacity = lanes + (
            SOLVE_QUEUE_PER_WORKER * lanes if queue_limit is None else queue_limit
        )
        self._ctx = multiprocessing.get_context("spawn")
        self._all = [_Worker(self._ctx, self.tasks) for _ in range(workers)]
        self._queue: queue.Queue[PoolTask | None] = queue.Queue()
        self._lock = threading.Lock()
        self._in_flight = 0
        self._inline = 0  # short tasks running in the server's threads (run_short_async)
        self._mean_s = 1.0  # running mean of a task's duration, for Retry-After
        self._threads: list[threading.Thread] = []
        self._closed = False

    def start(self) -> None:
        """Start the worker processes (without waiting for them) and the lanes now rather
        than on the first task; once (a lane restarts its own worker after a kill)."""
        with self._lock:
            if self._threads or self._closed:
                return
            self._threads = [
                threading.Thread(target=self._dispatch, args=(w,), daemon=True, name="solve-lane")
                for w in (self._all or [None])
            ]
        for w in self._all:
            w.launch()
        for t in self._threads:
            t.start()

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def retry_after_s(self) -> float:
        """How long the tasks in flight take to drain: a task's mean duration times their
        number over the lanes. A client that waits this long finds the queue short again,
        and refused clients retry spread out rather than all at once."""
        lo, hi = RETRY_AFTER_BOUNDS_S
        return min(hi, max(lo, self._mean_s * self._in_flight / max(1, self.workers)))

    def submit(self, task: str, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        """Admit the task (:class:`SolverBusyError` if the queue is full); its future gives
        the result, or :class:`SolveFailedError` / :class:`SolveTimeoutError`."""
        if task not in self.tasks:
            raise KeyError(f"no task {task!r}")
        self.start()
        with self._lock:
            if self._closed:
                raise SolverBusyError("the service is stopping", RETRY_AFTER_BOUNDS_S[0])
            if self._in_flight >= self.capacity:
                raise SolverBusyError(
                    f"{self._in_flight} solves and plans in flight, the most this service "
                    f"queues; retry later",
                    self.retry_after_s(),
                )
            self._in_flight += 1
        item = PoolTask(task, args, kwargs)
        self._queue.put(item)
        return item.future

    def run(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """The task's result, waited for in this thread."""
        return self.submit(task, *args, **kwargs).result()

    async def run_async(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """The task's result, awaited on the event loop (no thread waits for it)."""
        return await asyncio.wrap_future(self.submit(task, *args, **kwargs))

    async def run_short_async(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """A task its caller knows to take milliseconds (the solve route's small affine
        solve), run in a thread of the server's pool: without the hop to a worker and
        back (the arguments pickled, a pipe, two thread wake-ups; ~0.4 ms of CPU, issue
        14). Its refusals and crashes are the same :class:`SolveFailedError` as a
        worker's (:func:`run_task`). Where all :data:`INLINE_SLOTS` are taken, the
        timeout is under :data:`INLINE_TIMEOUT_MIN_S` or the pool is closing: as
        :meth:`run_async` (the workers, the queue's 429, the timeout)."""
        if task not in self.tasks:
            raise KeyError(f"no task {task!r}")
        with self._lock:
            inline = (
                not self._closed
                and self.timeout_s >= INLINE_TIMEOUT_MIN_S
                and self._inline < INLINE_SLOTS
            )
            self._inline += inline
        if not inline:
            return await self.run_async(task, *args, **kwargs)
        try:
            reply = await anyio.to_thread.run_sync(run_task, self.tasks[task], args, kwargs)
        finally:
            with self._lock:
                self._inline -= 1
        return _payload_of(reply)

    def solve(self, obs: Observations, method: str, options: dict[str, Any]) -> dict[str, Any]:
        return self.run("solve", obs, method, **options)

    def _dispatch(self, worker: _Worker | None) -> None:
        """A lane: take admitted tasks one by one and run them on ``worker`` (in this
        thread when there is none)."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            if not item.future.set_running_or_notify_cancel():
                self._finished(0.0)
                continue
            t0 = time.monotonic()
            try:
                if worker is None:
                    reply = run_task(self.tasks[item.task], item.args, item.kwargs)
                else:
                    reply = self._remote(worker, item.task, item.args, item.kwargs)
                item.future.set_result(_payload_of(reply))
            except BaseException as exc:  # SolveFailedError, SolveTimeoutError, SolverBusyError
                item.future.set_exception(exc)
            finally:
                self._finished(time.monotonic() - t0)

    def _finished(self, duration_s: float) -> None:
        with self._lock:
            self._in_flight -= 1
            if duration_s > 0:
                self._mean_s += 0.2 * (duration_s - self._mean_s)

    def _remote(
        self, worker: _Worker, task: str, args: tuple[Any, ...], kwargs: dict[str, Any]
    ) -> Reply:
        try:
            conn = worker.ensure()  # a worker's start-up does not count against the timeout
            conn.send((task, args, kwargs))
            if not conn.poll(self.timeout_s):
                worker.kill()
                raise SolveTimeoutError(f"the {task} took longer than {self.timeout_s:g} s")
            return conn.recv()
        except (EOFError, OSError):
            worker.kill()
            return "internal", f"the worker process died during the {task}", None

    def close(self) -> None:
        """Refuse new tasks, fail the queued ones, stop the lanes and the workers."""
        with self._lock:
            self._closed = True
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None and item.future.set_running_or_notify_cancel():
                item.future.set_exception(SolverBusyError("the service is stopping"))
        for _ in self._threads:
            self._queue.put(None)
        for w in self._all:
            w.kill()
        for t in self._threads:
            t.join(timeout=5)
