"""Race and kill -9 figures of the store on both backends (issue 18's closing note).

- race: two processes, each with its own store on one database (one SQLite file;
  one PostgreSQL database), released together by a barrier, each claiming the
  same robot (``create_job``); per round, how many won (exactly one must), and
  the claim's latency (p50, max).
- kill -9: a process holding a ``running`` job on the robot is killed with
  SIGKILL; another store then asks for the robot (``create_job``: a dead owner's
  job is interrupted on the way) until it gets it: the time from the kill to
  the robot being free, and whether the killed job ended ``interrupted``.
- service kill -9: ``motioncal serve`` (simulated arm in real time) killed
  mid-job and restarted: the time from the kill to the restarted service being
  ready with the job ``interrupted``.

PostgreSQL: the server of ``tests/service/conftest.py`` (Debian's binaries)
unless ``--database-url`` names one.

    python bench/fleet.py [--rounds 50] [--kills 10] [--service-kills 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import multiprocessing
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "service"))  # the tests' server and job holder

from test_service_server import SLOW_ROBOT, Server  # noqa: E402
from test_service_store import KILLED_OWNER  # noqa: E402

from service.store import PostgresStore, SqliteStore  # noqa: E402


def open_store(kind: str, target: str):
    return SqliteStore(target) if kind == "sqlite" else PostgresStore(target)


def _claimer(kind: str, target: str, barrier, results, rounds: int) -> None:
    store = open_store(kind, target)
    for i in range(rounds):
        barrier.wait(timeout=60)
        t0 = time.perf_counter()
        try:
            job = store.create_job({"round": i}, "arm", None, False)
            results.put((i, "won", time.perf_counter() - t0))
            barrier.wait(timeout=60)  # both have tried; free the robot for the next round
            store.update_job(job.id, state="cancelled")
        except Exception:
            results.put((i, "busy", time.perf_counter() - t0))
            barrier.wait(timeout=60)
        barrier.wait(timeout=60)
    store.close()


def race(kind: str, target: str, rounds: int) -> dict:
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(2), ctx.Queue()
    procs = [
        ctx.Process(target=_claimer, args=(kind, target, barrier, results, rounds))
        for _ in range(2)
    ]
    for p in procs:
        p.start()
    outcomes = [results.get(timeout=120) for _ in range(2 * rounds)]
    for p in procs:
        p.join(timeout=60)
    winners = [sum(o == "won" for r, o, _ in outcomes if r == i) for i in range(rounds)]
    latency_ms = sorted(1000 * t for _, _, t in outcomes)
    return {
        "rounds": rounds,
        "exactly_one": sum(w == 1 for w in winners),
        "p50_ms": statistics.median(latency_ms),
        "max_ms": latency_ms[-1],
    }


def _pythonpath() -> str:
    return os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])


def kill9(kind: str, target: str, rounds: int) -> dict:
    env = {**os.environ, "PYTHONPATH": _pythonpath()}
    survivor = open_store(kind, target)
    free_ms, interrupted = [], 0
    for _ in range(rounds):
        child = subprocess.Popen(
            [sys.executable, "-c", KILLED_OWNER, kind, target], stdout=subprocess.PIPE, env=env
        )
        job_id = child.stdout.readline().decode().strip()
        child.send_signal(signal.SIGKILL)
        t0 = time.perf_counter()
        child.wait()
        while True:
            try:
                mine = survivor.create_job({}, "arm", None, False)
                break
            except Exception:
                time.sleep(0.001)
        free_ms.append(1000 * (time.perf_counter() - t0))
        interrupted += survivor.get_job(job_id).state == "interrupted"
        survivor.update_job(mine.id, state="cancelled")
    survivor.close()
    return {
        "rounds": rounds,
        "interrupted": interrupted,
        "free_p50_ms": statistics.median(free_ms),
        "free_max_ms": max(free_ms),
    }


def service_kill9(kind: str, database_url: str | None, rounds: int) -> dict:
    """``motioncal serve`` killed mid-job and restarted (the tests' ``Server``)."""
    config = f'[robots.slow]\nurl = "{SLOW_ROBOT}"\nmodel = "ur5e"\n\n[cameras.sim]\nurl = "sim"\n'
    token = "bench-token"
    recover_s, interrupted = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp) / "data", token=token, config=config)
        server.env["PYTHONPATH"] = _pythonpath()
        if database_url:
            server.env["MOTIONCAL_DATABASE_URL"] = database_url
        import httpx

        auth = {"Authorization": f"Bearer {token}"}
        server.start()
        for _ in range(rounds):
            r = httpx.post(
                f"{server.url}/v1/calibrations", json={"robot": "slow"}, headers=auth, timeout=30
            )
            job_id = r.json()["id"]
            time.sleep(2.0)  # moving
            server.stop(signal.SIGKILL)
            t0 = time.perf_counter()
            server.start()
            state = httpx.get(f"{server.url}/v1/calibrations/{job_id}", headers=auth).json()
            recover_s.append(time.perf_counter() - t0)
            interrupted += state["state"] == "interrupted"
        server.stop()
    return {
        "rounds": rounds,
        "interrupted": interrupted,
        "restart_p50_s": statistics.median(recover_s),
        "restart_max_s": max(recover_s),
    }


def _postgres_server():
    spec = importlib.util.spec_from_file_location(
        "pg_conftest", ROOT / "tests" / "service" / "conftest.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.PostgresServer().start()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=50)
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--service-kills", type=int, default=3)
    parser.add_argument("--database-url")
    args = parser.parse_args()
    server = None
    if args.database_url is None:
        server = _postgres_server()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            targets = {
                "sqlite": str(Path(tmp) / "race.db"),
                "postgres": args.database_url or server.create_database(),
            }
            print("| backend | race rounds | exactly one won | claim p50 ms | claim max ms |")
            print("| --- | --- | --- | --- | --- |")
            for kind, target in targets.items():
                r = race(kind, target, args.rounds)
                print(
                    f"| {kind} | {r['rounds']} | {r['exactly_one']} | {r['p50_ms']:.1f} |"
                    f" {r['max_ms']:.1f} |"
                )
            print("\n| backend | kill -9 rounds | interrupted | robot free p50 ms | max ms |")
            print("| --- | --- | --- | --- | --- |")
            for kind, target in targets.items():
                k = kill9(kind, target + ("" if kind == "postgres" else ".kill"), args.kills)
                print(
                    f"| {kind} | {k['rounds']} | {k['interrupted']} | {k['free_p50_ms']:.1f} |"
                    f" {k['free_max_ms']:.1f} |"
                )
            if args.service_kills:
                print("\n| backend | serve kill -9 rounds | interrupted | restart p50 s | max s |")
                print("| --- | --- | --- | --- | --- |")
                for kind in targets:
                    url = (
                        None if kind == "sqlite" else args.database_url or server.create_database()
                    )
                    s = service_kill9(kind, url, args.service_kills)
                    print(
                        f"| {kind} | {s['rounds']} | {s['interrupted']} |"
                        f" {s['restart_p50_s']:.1f} | {s['restart_max_s']:.1f} |"
                    )
    finally:
        if server is not None:
            server.stop()


if __name__ == "__main__":
    main()
