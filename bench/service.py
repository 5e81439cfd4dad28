"""Benchmarks of the HTTP service: the solve load table, and ``POST /v1/solve`` against a
bare FastAPI echo.

``--load`` (the default): ``POST /v1/solve?method=auto`` with 1, 8, 32 and 64
concurrent clients, each sending solves back to back for ``--duration`` seconds
(a 429 is waited out as its ``Retry-After`` says and retried, and counted):
throughput, latency p50 / p99 of the solves that succeeded, errors by kind. The
payload is seed 000's scene through a pinhole camera, 8 views x 60 points (an
``auto`` solve of ~0.6 s on one core). During the 64-client level, the control
paths: ``/healthz`` latency, and a calibration job on the emulated UR
(``sim_backend.ur_emulator``) cancelled while the arm moves: the cancel's answer
time and the time until the emulated arm is at rest. ``--tree DIR`` serves the
code of another checkout (the "before" table of a change).

``--echo``: both servers run as their own uvicorn processes on loopback; this process is
the client (httpx). The payload is seed 000's 12 x 132 affine case
(``sim_backend.synthetic.seed000_scene``) solved with ``method=affine``; the
echo endpoint receives the same bytes and sends them back. Reported:

- latency p50 / p99 of sequential requests, and throughput with concurrent
  clients, for both servers; the ratio solve / echo is the figure;
- in-process CPU (best of 7 x 30 calls) of the steps a solve request makes (parsing, the
  plausibility limits, the solve), to read the ratio against, and the load
  average (the machine is shared: the figures move with it);
- memory per stored job: database bytes per job (observations of 12 x 132,
  a result, 30 events) and the server's resident memory growth per job after
  every job has been read back once over HTTP.

Measured for issue 12 (2 CPUs shared with seven other sessions, load average 12-15:
throughput is what the machine had left; the control paths are the figure):

    before (landed main: 1 worker, solves holding server threads)
    | clients | solves/s | p50 s | p99 s | 429s | errors |   after (2 workers, bounded queue)
    |       1 |     0.73 |  1.34 |  2.39 |    0 |      0 |   0.66   1.54   2.12     0   0
    |       8 |     0.75 |  8.52 | 11.74 |    0 |      0 |   0.73   8.60  12.32     0   0
    |      32 |     0.92 | 18.54 | 30.67 |    0 |      0 |   0.60  20.21  53.00    46   0
    |      64 |     0.99 | 37.71 | 58.40 |    0 |      0 |   0.99  33.40  70.14   179   0
    /healthz under 64 clients, median / max of 10: before 5 ms / 25,806 ms; after 4 / 222 ms.
    cancel of the moving emulated UR job: answered 38 ms (before, once the health calls
    had let the load drain) and 10 ms (after, under full load); arm at rest 304 / 241 ms.

Measured for issue 14 (the solve route's parse, in-process medians at load average 5):
the guarded parse (``load_document`` + ``parse_observations``: the bytes checked a second
time, ``json`` then pydantic on the dict) 2.12 ms; the route's one pass (``parse_body``:
pydantic's JSON parser from the bytes, the huge-integer scan) 0.81 ms; the solve itself
(``solve_affine``) 2.3-2.6 ms, already over a 0.9-1.1 ms echo. p50: solve 9.03 -> 8.31 ms,
echo 0.91-1.09 ms, ratio 9.9 -> 7.6 (the 2x of the issue needs the solve under an echo).

Measured for issue 14, second pass (h14d; ``--echo --tree`` the landed main, interleaved
rounds, load average 17 with a test suite running: the CPU column moves least). The
result's JSON is rendered in the worker (pydantic's serialiser) and crosses the pipe as
bytes; the views' poses are converted in one batch, complete tracks gathered by one
``fromiter``, finite float lists pass ``to_jsonable`` as they are:

    | endpoint            | p50 ms | CPU ms/req (server + workers) |
    | POST /v1/solve, new |   7.99 |  7.47                         |
    | POST /v1/solve, main|   9.96 |  9.40                         |
    | bare FastAPI echo   |   1.56 |  0.80                         |

    In-process CPU (best of 7 x 30, load 10): the worker's task 3.9 -> 3.2 ms, solve_affine
    2.6 -> 2.0 ms, the route's parse 0.8-1.0 ms. The 2x of the issue stays out of reach:
    the task alone (parse + solve_affine + result) is 2-3 echoes of CPU, and the service
    adds the middleware's depth check of the body (0.3-0.9 ms, service/input_guard.py),
    the hop to the worker and back (0.3-0.4 ms CPU against an in-thread pool), FastAPI's
    routing and the token check.

Measured for issue 14, third pass (h14g; ``--echo --tree`` the landed main, interleaved
rounds; runs 1-2 at load average 20-24 from five other sessions, where the CPU column and
the ratios are the figures, not the milliseconds). The body's depth is counted in one cheap pass
(``input_guard.deepest_nesting``: 0.11 ms instead of 0.6), a small affine solve runs in
the server's threads without the worker hop (``SolvePool.run_short_async``: bodies up to
``INLINE_BODY_BYTES``, one slot), and complete tracks are read in one pass:

    | run | endpoint             | p50 ms | p90 ms | CPU ms/req | p50 / echo | CPU / echo |
    | 1   | POST /v1/solve, new  |   5.55 |  16.95 |  5.73      |  4.73      |  9.6       |
    | 1   | POST /v1/solve, main |   7.47 |  27.80 |  7.70      |  6.36      | 12.8       |
    | 1   | bare FastAPI echo    |   1.17 |   2.00 |  0.60      |            |            |
    | 2   | POST /v1/solve, new  |  12.65 |  44.35 |  7.05      |  3.30      |  6.7       |
    | 2   | POST /v1/solve, main |  39.99 |  78.27 | 10.98      | 10.44      | 10.5       |
    | 2   | bare FastAPI echo    |   3.83 |  15.20 |  1.05      |            |            |
    | 3   | POST /v1/solve, new  |   5.21 |   9.25 |  4.90      |  4.02      |  7.0       |
    | 3   | POST /v1/solve, main |   6.99 |  13.44 |  6.93      |  5.40      |  9.9       |
    | 3   | bare FastAPI echo    |   1.29 |   2.60 |  0.70      |            |            |

    (run 3 at load average 1.4-3.2: the in-process task 2.92 ms, solve_affine 1.68 ms,
    parse_body 0.89 ms, the depth check 0.12 ms; 4 clients 143 solves/s, main 140.)

    (run 1 had two inline slots: 4 concurrent clients then got 49 solves/s against
    main's 86, the inline solves sharing the server's GIL; with one slot, run 2, 51
    against main's 30.) In-process, the ASGI app called directly (no uvicorn, load 22):
    the echo app 0.06 ms, the solve route with a task that returns at once 0.63 ms
    (middleware, routing, token, the thread hop), with the real task 4.7 ms. So the 2x is
    out of reach while the task (pydantic's parse 0.6-0.8 ms, at the floor of
    pydantic_core.from_json's 0.5 ms for 3,240 17-digit floats; the closed form ~2 ms of
    some twenty small LAPACK calls and the result's building) is several echoes of CPU.

Measured for issue 14, fourth pass (h14j; ``--echo --tree`` the landed main, interleaved
rounds, load average 12-15 from five other sessions: the CPU columns are the figures).
The huge-integer check runs on the few parsed values no limit bounds instead of a scan
of the body (``holds_huge_value``: 0.2 ms -> 1 us); the parse's flat array of the
points is kept per view for ``complete_tracks``; the depth check skips its split where
no string holds a bracket; the closed form drops scipy's orthonormality check of the
motions, copies no inlier tracks and reprojects in one product:

    | run | endpoint             | p50 ms | p90 ms | CPU ms/req | 4 clients req/s | p50 / echo |
    | 1   | POST /v1/solve, new  |  10.55 |  16.02 |  4.67      | 120.5           |  8.00      |
    | 1   | POST /v1/solve, main |  12.38 |  16.32 |  5.23      |  82.1           |  9.39      |
    | 1   | bare FastAPI echo    |   1.32 |   6.02 |  0.53      | 324.7           |            |
    | 2   | POST /v1/solve, new  |  16.95 |  27.04 |  5.90      |  90.9           |  4.36      |
    | 2   | POST /v1/solve, main |  20.10 |  32.24 |  7.07      |  43.6           |  5.17      |
    | 2   | bare FastAPI echo    |   3.89 |   8.17 |  0.80      | 201.7           |            |
    | 3   | POST /v1/solve, new  |  12.92 |  23.80 |  4.53      |  95.4           | 11.20      |
    | 3   | POST /v1/solve, main |  12.82 |  24.68 |  5.03      |  90.3           | 11.11      |
    | 3   | bare FastAPI echo    |   1.15 |   8.09 |  0.50      | 390.7           |            |

    (run 3 at load 6-7, its latencies moved by the other sessions' bursts: the CPU
    column is its figure; in-process task 2.29 / 2.72 ms, solve_affine 1.28 / 1.54.)

    in-process CPU ms (best of 3 x 7 x 30, run 1 | run 2), new / main:
      the route's parse (parse_body)   0.674 / 0.916 | 0.772 / 0.881
      solve_affine                     1.278 / 1.693 | 1.453 / 1.574
      the whole task (solve_document)  2.357 / 2.893 | 2.511 / 2.834
      the depth check (check_bytes)    0.093 / 0.119 | 0.094 / 0.122
      json.loads 0.90, pydantic_core.from_json 0.35 (orjson is not installed)

    The 2x stays out of reach: the task alone is 4-5 echoes of CPU. What is left of it:
    pydantic's parse at 0.40 ms (from_json alone 0.35) plus 0.1 ms of the limits' flat
    array; solve_affine ~1.3 ms, of which the 24 x 132 SVD 0.16, scipy's rotation
    vectors 0.015, some 60 small numpy calls of 2-10 us, the result's to_jsonable of the
    132 points 0.12 (solver/documents/result.py); the route's FastAPI and middleware
    0.3 ms and the thread hop 0.1 (an executor measured the same).

    .venv/bin/python bench/service.py [--load] [--duration 10] [--tree DIR]
    .venv/bin/python bench/service.py --echo [--requests 300] [--clients 4] [--jobs 200]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from fastapi import FastAPI, Request, Response

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TOKEN = "bench-token"
HEADERS = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}


def echo_app() -> FastAPI:
    """The floor: FastAPI receiving the payload and sending it back, nothing else."""
    app = FastAPI()

    @app.post("/echo")
    async def echo(request: Request) -> Response:
        return Response(await request.body(), media_type="application/json")

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok"}

    return app


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(url: str, timeout: float = 60.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within {timeout} s")


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def best_cpu_ms(step: Callable[[], object], n: int, rounds: int = 7) -> float:
    """CPU ms of one call of ``step``: the best of ``rounds`` means over ``n`` calls (the
    process's CPU time, which the machine's load moves least)."""
    best = float("inf")
    for _ in range(rounds):
        t0 = time.process_time()
        for _ in range(n):
            step()
        best = min(best, (time.process_time() - t0) / n)
    return 1e3 * best


def throughput(url: str, payload: bytes, clients: int, per_client: int) -> float:
    import httpx

    errors: list[BaseException] = []

    def worker() -> None:
        try:
            with httpx.Client(headers=HEADERS, timeout=60.0) as client:
                for _ in range(per_client):
                    client.post(url, content=payload).raise_for_status()
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=600)
    elapsed = time.perf_counter() - t0
    if errors:
        raise errors[0]
    return clients * per_client / elapsed


def db_bytes(data_dir: Path) -> int:
    """The database file and its WAL and shared-memory files."""
    return sum(p.stat().st_size for p in data_dir.glob("motioncal.db*"))


def store_jobs(data_dir: Path, doc: dict, result: dict, n: int) -> list[str]:
    from service.store import SqliteStore

    store = SqliteStore(data_dir / "motioncal.db")
    ids = []
    for i in range(n):
        job = store.create_job({"method": "affine", "i": i}, None, "sim", False)
        for k in range(30):
            store.append_event(job.id, {"type": "progress", "index": k % 12, "total": 12})
        store.put_observations(job.id, doc)
        store.put_result(job.id, result)
        store.update_job(job.id, state="succeeded", verdict=result["verdict"])
        ids.append(job.id)
    store.close()
    return ids


def start_service(tree: Path, data_dir: Path, port: int, config: str = "") -> subprocess.Popen:
    """``motioncal serve`` from the checkout ``tree`` on loopback ``port``."""
    (data_dir / "motioncal.toml").write_text(config)
    env = {**os.environ, "MOTIONCAL_TOKEN": TOKEN, "PYTHONPATH": str(tree)}
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port),
         "--data-dir", str(data_dir), "--config", str(data_dir / "motioncal.toml"),
         "--log-level", "warning"],
        env=env, cwd=tree,
    )  # fmt: skip


def stop_processes(*procs: subprocess.Popen) -> None:
    for proc in procs:
        proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()


# --------------------------------------------------------------------------- load table

LOAD_CLIENTS = (1, 8, 32, 64)
REQUEST_TIMEOUT_S = 180.0
MAX_RETRY_AFTER_S = 60.0
"""A client waits what ``Retry-After`` says, but at most this, before it retries a 429."""


def solve_until(url: str, payload: bytes, stop_at: float, out: list[tuple[float, str]]) -> int:
    """Solves back to back until ``stop_at``; each as (latency, outcome) in ``out``
    (outcome "ok", an HTTP status or an exception's name); returns the 429s met."""
    import httpx

    refused = 0
    with httpx.Client(headers=HEADERS, timeout=REQUEST_TIMEOUT_S) as client:
        while time.monotonic() < stop_at:
            t0 = time.perf_counter()
            while True:
                try:
                    r = client.post(url, content=payload)
                except httpx.HTTPError as exc:
                    out.append((time.perf_counter() - t0, type(exc).__name__))
                    break
                if r.status_code != 429:
                    out.append(
                        (time.perf_counter() - t0, "ok" if r.is_success else str(r.status_code))
                    )
                    break
                refused += 1
                time.sleep(min(float(r.headers.get("retry-after", 1)), MAX_RETRY_AFTER_S))
    return refused


def load_level(url: str, payload: bytes, clients: int, duration_s: float) -> dict:
    """``clients`` threads solving for ``duration_s`` (requests started before the end
    finish); throughput of successes over the whole time, their p50 / p99."""
    out: list[tuple[float, str]] = []
    refused: list[int] = []
    stop_at = time.monotonic() + duration_s
    threads = [
        threading.Thread(target=lambda: refused.append(solve_until(url, payload, stop_at, out)))
        for _ in range(clients)
    ]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=duration_s + 2 * REQUEST_TIMEOUT_S)
    elapsed = time.perf_counter() - t0
    ok = np.array([lat for lat, outcome in out if outcome == "ok"])
    errors: dict[str, int] = {}
    for _, outcome in out:
        if outcome != "ok":
            errors[outcome] = errors.get(outcome, 0) + 1
    return {
        "clients": clients,
        "solves": len(ok),
        "throughput": len(ok) / elapsed,
        "p50": float(np.percentile(ok, 50)) if len(ok) else float("nan"),
        "p99": float(np.percentile(ok, 99)) if len(ok) else float("nan"),
        "errors": errors,
        "refused": sum(refused),
    }


def timed(call: Callable[[], object]) -> tuple[float, object]:
    t0 = time.perf_counter()
    value = call()
    return time.perf_counter() - t0, value


def control_probe(base: str, emulator: object, delay_s: float, report: dict) -> None:
    """Under load (after ``delay_s``): /healthz latencies, then a calibration job on the
    emulated UR cancelled while the arm moves: the cancel's answer time and the time
    from the cancel to the arm at rest."""
    import httpx

    time.sleep(delay_s)
    with httpx.Client(headers=HEADERS, timeout=REQUEST_TIMEOUT_S) as client:
        health = []
        for _ in range(10):
            dt, r = timed(lambda: client.get(f"{base}/healthz"))
            health.append(dt if r.status_code == 200 else float("inf"))
            time.sleep(0.2)
        report["healthz"] = health
        dt, r = timed(lambda: client.post(f"{base}/v1/calibrations", json={"robot": "ur"}))
        report["start_s"], report["start_status"] = dt, r.status_code
        if r.status_code != 202:
            report["cancel"] = f"start answered {r.status_code}: {r.text[:200]}"
            return
        job = r.json()["id"]
        deadline = time.monotonic() + REQUEST_TIMEOUT_S
        while not emulator.state()["moving"]:  # type: ignore[attr-defined]
            if time.monotonic() > deadline:
                report["cancel"] = "the arm never moved"
                return
            time.sleep(0.02)
        time.sleep(0.3)  # well into the motion
        t0 = time.perf_counter()
        r = client.post(f"{base}/v1/calibrations/{job}/cancel")
        report["cancel_s"], report["cancel_status"] = time.perf_counter() - t0, r.status_code
        while emulator.state()["moving"]:  # type: ignore[attr-defined]
            if time.perf_counter() - t0 > REQUEST_TIMEOUT_S:
                break
            time.sleep(0.005)
        report["still_s"] = time.perf_counter() - t0


def load_bench(args: argparse.Namespace) -> None:
    from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
    from sim_backend.ur_emulator import EmulatorProcess

    doc, _ = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=8, n_points=60,
        noise_px=0.5,
    )  # fmt: skip
    payload = json.dumps(doc).encode()
    tree = Path(args.tree).resolve() if args.tree else ROOT
    tmp = Path(tempfile.mkdtemp(prefix="motioncal-bench-"))
    port = free_port()
    load0 = os.getloadavg()[0]
    with EmulatorProcess(unlock_hold_s=0.2) as emu:
        config = (
            f"[motion]\nmax_speed = 0.25\nmax_acceleration = 1.0\n"
            f'[robots.ur]\nurl = "ur://{emu.host}?lock_dir={tmp / "locks"}"\nmodel = "ur5e"\n'
            f'[cameras.sim]\nurl = "sim"\n'
        )
        service = start_service(tree, tmp, port, config)
        try:
            base = f"http://127.0.0.1:{port}"
            wait_ready(f"{base}/healthz")
            url = f"{base}/v1/solve?method=auto"
            load_level(url, payload, 2, 5.0)  # warm-up: the first solves of the workers
            rows, probe = [], {}
            for clients in LOAD_CLIENTS:
                prober = None
                if clients == max(LOAD_CLIENTS):
                    prober = threading.Thread(target=control_probe, args=(base, emu, 2.0, probe))
                    prober.start()
                rows.append(load_level(url, payload, clients, args.duration))
                rows[-1]["load"] = os.getloadavg()[0]
                if prober is not None:
                    prober.join(timeout=2 * REQUEST_TIMEOUT_S)
        finally:
            stop_processes(service)
    print(
        f"tree {tree}; POST /v1/solve?method=auto, {len(payload) / 1024:.1f} KiB "
        f"(8 views x 60 points), {args.duration:g} s per level; "
        f"{os.cpu_count()} CPUs, load average {load0:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    print("| clients | solves | solves/s | p50 s | p99 s | 429s retried | errors | load avg |")
    print("|---:|---:|---:|---:|---:|---:|---|---:|")
    for r in rows:
        errors = ", ".join(f"{k} x{v}" for k, v in sorted(r["errors"].items())) or "0"
        print(
            f"| {r['clients']} | {r['solves']} | {r['throughput']:.2f} | {r['p50']:.2f} | "
            f"{r['p99']:.2f} | {r['refused']} | {errors} | {r['load']:.1f} |"
        )
    health = np.array(probe.get("healthz", [float("nan")]))
    print(
        f"under {max(LOAD_CLIENTS)} clients: /healthz median {1e3 * np.median(health):.0f} ms, "
        f"max {1e3 * health.max():.0f} ms ({len(health)} calls)"
    )
    if "cancel_s" in probe:
        print(
            f"  calibration start {probe['start_s']:.2f} s; cancel of the moving UR job answered "
            f"{probe['cancel_status']} in {1e3 * probe['cancel_s']:.0f} ms, "
            f"arm at rest {1e3 * probe['still_s']:.0f} ms after the cancel was sent"
        )
    else:
        print(f"  cancel probe: {probe.get('cancel')}")


# --------------------------------------------------------------------------- echo comparison


def in_process_steps() -> dict[str, float]:
    """CPU ms (:func:`best_cpu_ms`) of each step of a 12 x 132 affine solve request, in the
    code this process imports (``--in-process-json TREE`` imports another checkout's)."""
    import pydantic_core

    from service.api.solve import parse_body, result_json, solve_document
    from service.input_guard import check_bytes, load_document
    from sim_backend.synthetic import seed000_scene
    from solver.affine import solve_affine
    from solver.documents.observations import parse_observations, parse_observations_json

    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    payload = json.dumps(doc).encode()
    obs = parse_observations(doc)
    result = solve_affine(obs)
    steps = {
        "json.loads alone": lambda: json.loads(payload),
        "pydantic_core.from_json alone": lambda: pydantic_core.from_json(payload),
        "parse_observations_json (limits included)": lambda: parse_observations_json(payload),
        "the middleware's depth check (check_bytes)": lambda: check_bytes(payload),
        "the route's parse (parse_body)": lambda: parse_body(payload),
        "the guarded parse (load_document + parse)": lambda: parse_observations(
            load_document(payload)
        ),
        "solve_affine": lambda: solve_affine(obs),
        "the response's JSON (result_json)": lambda: result_json(result),
        "the whole task (solve_document)": lambda: solve_document(
            payload, "affine", "substituted", 10**6
        ),
    }
    return {name: best_cpu_ms(step, 30) for name, step in steps.items()}


def in_process_table(trees: list[Path], rounds: int = 3) -> str:
    """:func:`in_process_steps` of each checkout, each in its own process, in ``rounds``
    that take turns (the best of them kept): a table, this checkout first."""
    best: list[dict[str, float]] = [{} for _ in trees]
    for _ in range(rounds):
        for k, tree in enumerate(trees):
            out = subprocess.run(
                [sys.executable, __file__, "--in-process-json", str(tree)],
                env={**os.environ, "PYTHONPATH": str(tree)},
                capture_output=True, text=True, check=True,
            ).stdout  # fmt: skip
            for name, ms in json.loads(out).items():
                best[k][name] = min(ms, best[k].get(name, float("inf")))
    head = f"in-process CPU ms, best of {rounds} x 7 x 30 calls"
    names = [f"{tree.name:>10s}" for tree in trees]
    lines = [f"{head:48s} " + " ".join(names) + ("  ratio" if len(trees) > 1 else "")]
    for name, ms in best[0].items():
        cells = " ".join(f"{b.get(name, float('nan')):10.3f}" for b in best)
        ratio = f"  {ms / best[1][name]:5.2f}" if len(trees) > 1 and name in best[1] else ""
        lines.append(f"  {name:46s} {cells}{ratio}")
    return "\n".join(lines)


def echo_bench(args: argparse.Namespace) -> None:
    import httpx

    from sim_backend.synthetic import seed000_scene
    from solver.affine import solve_affine
    from solver.documents.observations import parse_observations

    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    payload = json.dumps(doc).encode()
    result = solve_affine(parse_observations(doc))
    in_process = in_process_table([ROOT] + ([Path(args.tree)] if args.tree else []))
    load0 = os.getloadavg()[0]

    tmp = Path(tempfile.mkdtemp(prefix="motioncal-bench-"))
    trees = [("POST /v1/solve (affine)", ROOT)]
    if args.tree:
        trees.append((f"  the same, {Path(args.tree).name}", Path(args.tree)))
    ports = [free_port() for _ in range(len(trees) + 1)]
    services = []
    for k, (_, tree) in enumerate(trees):
        (tmp / str(k)).mkdir()
        services.append(start_service(tree, tmp / str(k), ports[k]))
    service = services[0]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    echo = subprocess.Popen([sys.executable, __file__, "--echo-server", str(ports[-1])], env=env)
    try:
        for port in ports:
            wait_ready(f"http://127.0.0.1:{port}/healthz", timeout=300.0)
        for proc in services:
            settle(proc.pid)
        endpoints = [
            (name, f"http://127.0.0.1:{port}/v1/solve?method=affine", proc.pid)
            for (name, _), port, proc in zip(trees, ports, services, strict=False)
        ]
        endpoints.append(("bare FastAPI echo", f"http://127.0.0.1:{ports[-1]}/echo", echo.pid))
        rows = interleaved(endpoints, payload, args.requests)
        for k, (_, url, _) in enumerate(endpoints):
            rows[k]["tput"] = throughput(
                url, payload, args.clients, max(1, args.requests // args.clients)
            )
        print(
            f"payload {len(payload) / 1024:.1f} KiB: 12 views x 132 points; "
            f"{args.requests} sequential requests each, interleaved in rounds; "
            f"{args.clients} concurrent clients"
        )
        head = f"{'endpoint':26s} {'p50 ms':>8s} {'p90 ms':>8s} {'p99 ms':>8s} {'req/s':>8s}"
        print(head + f" {'CPU ms/req':>10s}")
        for (name, _, _), row in zip(endpoints, rows, strict=True):
            cells = " ".join(f"{1e3 * row[q]:8.2f}" for q in ("p50", "p90", "p99"))
            print(f"{name:26s} {cells} {row['tput']:8.1f} {1e3 * row['cpu']:10.2f}")
        e = rows[-1]
        for (name, _, _), s in zip(endpoints[:-1], rows[:-1], strict=True):
            ratios = " ".join(f"{s[q] / e[q]:8.2f}" for q in ("p50", "p90", "p99"))
            ratios += f" {s['tput'] / e['tput']:8.2f} {s['cpu'] / e['cpu']:10.2f}"
            print(f"{'ratio / echo: ' + name.strip()[:12]:26s} {ratios}")
        print(in_process)
        print(f"load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")

        size0 = db_bytes(tmp / "0")
        rss0 = rss_kib(service.pid)
        ids = store_jobs(tmp / "0", doc, result, args.jobs)
        with httpx.Client(headers=HEADERS, timeout=30.0) as client:
            base = f"http://127.0.0.1:{ports[0]}/v1/calibrations"
            for job_id in ids:
                client.get(f"{base}/{job_id}").raise_for_status()
                client.get(f"{base}/{job_id}/observations").raise_for_status()
            listed = client.get(base, params={"limit": 500}).json()["total"]
        rss1 = rss_kib(service.pid)
        size1 = db_bytes(tmp / "0")
        print(
            f"\n{args.jobs} jobs stored ({listed} listed): 12x132 observations, result, 30 events"
        )
        per_job = (size1 - size0) / args.jobs / 1024
        print(f"  database bytes per job          {per_job:8.1f} KiB")
        print(f"  server RSS growth per job read  {(rss1 - rss0) / args.jobs:8.1f} KiB "
              f"(RSS {rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MiB)")  # fmt: skip
    finally:
        stop_processes(*services, echo)


def process_cpu_s(pid: int) -> float:
    """CPU seconds of process ``pid`` and its children (a service's solver workers)."""
    total = 0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if entry.name == str(pid) or fields[1] == str(pid):
            total += int(fields[11]) + int(fields[12])  # utime, stime
    return total / os.sysconf("SC_CLK_TCK")


def settle(pid: int, quiet_cpu_s: float = 0.05, period_s: float = 1.0) -> None:
    """Wait until process ``pid`` and its children (solver workers importing the solvers
    after the service answers: seconds of CPU) use under ``quiet_cpu_s`` per
    ``period_s``, so that their start is not counted in the CPU per request."""
    for _ in range(120):
        before = process_cpu_s(pid)
        time.sleep(period_s)
        if process_cpu_s(pid) - before < quiet_cpu_s:
            return


def interleaved(
    endpoints: list[tuple[str, str, int]], payload: bytes, n: int, rounds: int = 10
) -> list[dict[str, float]]:
    """Sequential requests to every endpoint, in rounds that take turns (the machine's
    load then weighs on each alike): p50, p99, and the server's CPU per request
    (its processes' CPU time, workers included: what the load moves least)."""
    import httpx

    lat: list[list[float]] = [[] for _ in endpoints]
    cpu = [0.0 for _ in endpoints]
    per_round = max(1, n // rounds)
    with httpx.Client(headers=HEADERS, timeout=180.0) as client:
        for _, url, _ in endpoints:
            for _ in range(20):  # warm-up (the first solve waits for its worker's start)
                client.post(url, content=payload).raise_for_status()
        for _ in range(rounds):
            for k, (_, url, pid) in enumerate(endpoints):
                c0 = process_cpu_s(pid)
                for _ in range(per_round):
                    t0 = time.perf_counter()
                    client.post(url, content=payload).raise_for_status()
                    lat[k].append(time.perf_counter() - t0)
                cpu[k] += process_cpu_s(pid) - c0
    return [
        {"p50": float(np.percentile(t, 50)), "p90": float(np.percentile(t, 90)),
         "p99": float(np.percentile(t, 99)), "cpu": c / len(t)}
        for t, c in zip(lat, cpu, strict=True)
    ]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--echo", action="store_true", help="the solve / echo comparison")
    parser.add_argument("--load", action="store_true", help="the load table (the default)")
    parser.add_argument("--duration", type=float, default=10.0, help="s per load level")
    parser.add_argument(
        "--tree",
        help="--load: serve the code of this checkout (default: this one); "
        "--echo: a second solve server from it, beside this checkout's",
    )
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--echo-server", type=int, metavar="PORT", help=argparse.SUPPRESS)
    parser.add_argument("--in-process-json", metavar="TREE", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.in_process_json:  # the steps of another checkout: its code first on the path
        sys.path.insert(0, str(Path(args.in_process_json).resolve()))
        print(json.dumps(in_process_steps()))
        return
    if args.echo_server:
        import uvicorn

        uvicorn.run(echo_app(), host="127.0.0.1", port=args.echo_server, log_level="warning")
        return
    if args.load or not args.echo:
        load_bench(args)
    if args.echo:
        echo_bench(args)


if __name__ == "__main__":
    main()
