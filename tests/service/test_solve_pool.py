"""The solve pool's short tasks (service/solve_pool.py, ``SolvePool.run_short_async``, issue 14):
run in a thread of this process while a slot is free and the timeout is long, else on the
workers; refusals are the workers' ``SolveFailedError`` either way."""

from __future__ import annotations

import asyncio
import os
import threading

import pytest

from service.solve_pool import INLINE_SLOTS, INLINE_TIMEOUT_MIN_S, SolveFailedError, SolvePool


def refuse(why: str) -> None:
    raise ValueError(why)


TASKS = {"pid": os.getpid, "refuse": refuse}


@pytest.fixture
def pool():
    pool = SolvePool(1, 60.0, TASKS)
    pool.start()
    yield pool
    pool.close()


def test_a_short_task_runs_in_this_process_without_the_worker(pool) -> None:
    assert asyncio.run(pool.run_short_async("pid")) == os.getpid()
    assert asyncio.run(pool.run_async("pid")) != os.getpid()  # the worker's own
    assert pool._inline == 0 and pool.in_flight == 0


def test_a_short_task_refused_is_the_workers_refusal(pool) -> None:
    with pytest.raises(SolveFailedError) as inline:
        asyncio.run(pool.run_short_async("refuse", "no"))
    with pytest.raises(SolveFailedError) as remote:
        asyncio.run(pool.run_async("refuse", "no"))
    assert (inline.value.kind, str(inline.value)) == (remote.value.kind, str(remote.value))
    assert inline.value.kind == "bad_input" and pool._inline == 0


def test_a_short_timeout_sends_short_tasks_to_the_workers(pool) -> None:
    pool.timeout_s = INLINE_TIMEOUT_MIN_S / 2  # no thread could enforce it
    assert asyncio.run(pool.run_short_async("pid")) != os.getpid()


def test_short_tasks_beyond_the_slots_go_to_the_workers(pool) -> None:
    release, started = threading.Event(), threading.Barrier(INLINE_SLOTS + 1)

    def hold() -> int:
        started.wait(30)
        release.wait(30)
        return os.getpid()

    pool.tasks["hold"] = hold  # this process only: the worker never runs it

    async def main() -> list[int]:
        held = [asyncio.create_task(pool.run_short_async("hold")) for _ in range(INLINE_SLOTS)]
        await asyncio.to_thread(started.wait, 30)  # every slot taken
        beyond = await pool.run_short_async("pid")
        release.set()
        return [beyond, *await asyncio.gather(*held)]

    try:
        beyond, *held = asyncio.run(main())
    finally:
        release.set()
    assert beyond != os.getpid() and held == [os.getpid()] * INLINE_SLOTS
