"""Benchmark of the HTTP service: ``POST /v1/solve`` against a bare FastAPI echo.

Both servers run as their own uvicorn processes on loopback; this process is
the client (httpx). The payload is seed 000's 12 x 132 affine case
(``sim_backend.synthetic.seed000_scene``) solved with ``method=affine``; the
echo endpoint receives the same bytes and sends them back. Reported:

- latency p50 / p99 of sequential requests, and throughput with concurrent
  clients, for both servers; the ratio solve / echo is the figure;
- in-process medians of the steps a solve request makes (parsing, the
  plausibility limits, the solve), to read the ratio against, and the load
  average (the machine is shared: the figures move with it);
- memory per stored job: database bytes per job (observations of 12 x 132,
  a result, 30 events) and the server's resident memory growth per job after
  every job has been read back once over HTTP.

    .venv/bin/python bench/service.py [--requests 300] [--clients 4] [--jobs 200]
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


def median_ms(step: Callable[[], object], n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def latencies(url: str, payload: bytes, n: int) -> np.ndarray:
    import httpx

    out = np.empty(n)
    with httpx.Client(headers=HEADERS, timeout=30.0) as client:
        for _ in range(20):  # warm-up
            client.post(url, content=payload).raise_for_status()
        for i in range(n):
            t0 = time.perf_counter()
            r = client.post(url, content=payload)
            out[i] = time.perf_counter() - t0
            r.raise_for_status()
    return out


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--echo-server", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo_server:
        import uvicorn

        uvicorn.run(echo_app(), host="127.0.0.1", port=args.echo_server, log_level="warning")
        return

    import httpx

    from sim_backend.synthetic import seed000_scene
    from solver.affine import solve_affine
    from solver.documents.observations import parse_observations, parse_observations_json

    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    payload = json.dumps(doc).encode()
    obs = parse_observations(doc)
    result = solve_affine(obs)
    steps = {
        "parse_observations_json (with the plausibility limits)": lambda: parse_observations_json(
            payload
        ),
        "solve_affine": lambda: solve_affine(obs),
    }
    in_process = {name: median_ms(step, 50) for name, step in steps.items()}
    load0 = os.getloadavg()[0]

    tmp = Path(tempfile.mkdtemp(prefix="motioncal-bench-"))
    ports = free_port(), free_port()
    env = {**os.environ, "MOTIONCAL_TOKEN": TOKEN, "PYTHONPATH": str(ROOT)}
    service = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(ports[0]),
         "--data-dir", str(tmp), "--log-level", "warning"],
        env=env, cwd=ROOT,
    )  # fmt: skip
    echo = subprocess.Popen([sys.executable, __file__, "--echo-server", str(ports[1])], env=env)
    try:
        wait_ready(f"http://127.0.0.1:{ports[0]}/healthz")
        wait_ready(f"http://127.0.0.1:{ports[1]}/healthz")
        solve_url = f"http://127.0.0.1:{ports[0]}/v1/solve?method=affine"
        echo_url = f"http://127.0.0.1:{ports[1]}/echo"
        rows = []
        for name, url in (("POST /v1/solve (affine)", solve_url), ("bare FastAPI echo", echo_url)):
            lat = latencies(url, payload, args.requests)
            tput = throughput(url, payload, args.clients, max(1, args.requests // args.clients))
            rows.append((name, np.percentile(lat, 50), np.percentile(lat, 99), tput))
        print(
            f"payload {len(payload) / 1024:.1f} KiB: 12 views x 132 points; "
            f"{args.requests} sequential requests, {args.clients} concurrent clients"
        )
        print(f"{'endpoint':26s} {'p50 ms':>8s} {'p99 ms':>8s} {'req/s':>8s}")
        for name, p50, p99, tput in rows:
            print(f"{name:26s} {1e3 * p50:8.2f} {1e3 * p99:8.2f} {tput:8.1f}")
        (_, s50, s99, st), (_, e50, e99, et) = rows
        print(f"{'ratio solve / echo':26s} {s50 / e50:8.2f} {s99 / e99:8.2f} {st / et:8.2f}")
        print("in-process medians: " + ", ".join(f"{k} {v:.2f} ms" for k, v in in_process.items()))
        print(f"load average (1 min) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")

        size0 = db_bytes(tmp)
        rss0 = rss_kib(service.pid)
        ids = store_jobs(tmp, doc, result, args.jobs)
        with httpx.Client(headers=HEADERS, timeout=30.0) as client:
            base = f"http://127.0.0.1:{ports[0]}/v1/calibrations"
            for job_id in ids:
                client.get(f"{base}/{job_id}").raise_for_status()
                client.get(f"{base}/{job_id}/observations").raise_for_status()
            listed = client.get(base, params={"limit": 500}).json()["total"]
        rss1 = rss_kib(service.pid)
        size1 = db_bytes(tmp)
        print(
            f"\n{args.jobs} jobs stored ({listed} listed): 12x132 observations, result, 30 events"
        )
        per_job = (size1 - size0) / args.jobs / 1024
        print(f"  database bytes per job          {per_job:8.1f} KiB")
        print(f"  server RSS growth per job read  {(rss1 - rss0) / args.jobs:8.1f} KiB "
              f"(RSS {rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MiB)")  # fmt: skip
    finally:
        for proc in (service, echo):
            proc.terminate()
        for proc in (service, echo):
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    main()
