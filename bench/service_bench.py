"""Planning-service benchmark (`make bench-service`): writes bench/results/service.md.

1. Service overhead: POST -> succeeded wall time minus the planner's own time (stats.timings.total),
   eth_bigben, on the embedded default and on Redis + PostgreSQL (target <= 0.3 s).
2. GET /plans/<id> latency, p50 and p99, under 100 concurrent clients (loopback, bounded count;
   target p99 <= 50 ms).
3. Plans per minute with 1 and 2 workers on a small mesh (should scale with workers).

Every figure comes from real processes started by spiral_inspect.service_stack. Not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import psycopg

from spiral_inspect.service_stack import REPO, ServiceStack, wait_for_status

MESHES = REPO.parent / "shared" / "meshes"
PG_ADMIN = "postgresql://postgres@127.0.0.1:5432/test"
REDIS_URL = "redis://127.0.0.1:6379/0"
RESULTS = REPO / "bench" / "results" / "service.md"


def post(client: httpx.Client, mesh: Path) -> str:
    r = client.post("/plans", files={"mesh": (mesh.name, mesh.read_bytes())})
    r.raise_for_status()
    return r.json()["id"]


class Deployment:
    """A stack on the embedded default or on a fresh PostgreSQL database + Redis."""

    def __init__(self, kind: str, workdir: Path, workers: int = 1, api_workers: int = 1, rate_limit: str | None = "0",
                 repo: Path = REPO):
        self.kind, self.db_name = kind, None
        run = uuid.uuid4().hex[:8]
        if kind == "embedded":
            env = {"DATABASE_URL": f"sqlite:///{workdir}/{run}.sqlite3", "BROKER_URL": f"filesystem://{workdir}/{run}-broker"}
        else:
            self.db_name = f"svc_bench_{run}"
            with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
                conn.execute(f'CREATE DATABASE "{self.db_name}"')
            env = {"DATABASE_URL": f"postgresql://postgres@127.0.0.1:5432/{self.db_name}", "BROKER_URL": REDIS_URL,
                   "PLAN_QUEUE": f"plans-bench-{run}"}
        # the server's own latency and throughput: every client here shares one address, so the
        # per-client rate limit (issue 5; bench.load_bench measures it) is off unless asked for
        # (rate_limit None: the service's default)
        if rate_limit is not None:
            env["RATE_LIMIT_PER_S"] = rate_limit
        self.stack = ServiceStack(env, workdir / "logs", workers=workers, name=f"{kind}-{run}",
                                  api_workers=api_workers, repo=repo)

    def __enter__(self) -> ServiceStack:
        try:
            return self.stack.start()
        except BaseException:
            self.__exit__()
            raise

    def __exit__(self, *exc) -> None:
        self.stack.stop()
        if self.db_name:
            with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
                conn.execute(f'DROP DATABASE IF EXISTS "{self.db_name}" WITH (FORCE)')


def overhead(kind: str, workdir: Path, runs: int) -> dict:
    mesh = MESHES / "eth_bigben.stl"
    rows = []
    with Deployment(kind, workdir) as stack, httpx.Client(base_url=stack.url, timeout=60) as client:
        wait_for_status(client, post(client, mesh))          # warm-up: the first plan of a child imports the planner
        for _ in range(runs):
            started = time.perf_counter()
            done = wait_for_status(client, post(client, mesh), interval=0.005)
            total = time.perf_counter() - started
            assert done["status"] == "succeeded", done
            planner = done["stats"]["timings"]["total"]
            rows.append((total, planner, total - planner))
    over = [r[2] for r in rows]
    return {"kind": kind, "runs": runs, "total_median": statistics.median(r[0] for r in rows),
            "planner_median": statistics.median(r[1] for r in rows), "overhead_median": statistics.median(over),
            "overhead_max": max(over)}


async def _poll(host: str, port: int, path: str, clients: int, per_client: int, interval: float) -> list[float]:
    """`clients` keep-alive connections, each GETting `path` `per_client` times, `interval` s apart
    (0: closed loop). A bare HTTP/1.1 client, so the client's own cost stays small next to the server's."""
    request = f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()
    latencies: list[float] = []

    async def one_client(offset: float):
        await asyncio.sleep(offset)         # spread the clients over one interval
        reader, writer = await asyncio.open_connection(host, port)
        for _ in range(per_client):
            started = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            status = int(head.split(b" ", 2)[1])
            length = int(next(line.split(b":", 1)[1] for line in head.split(b"\r\n")
                              if line.lower().startswith(b"content-length:")))
            await reader.readexactly(length)
            latencies.append(time.perf_counter() - started)
            assert status == 200, status
            if interval:
                await asyncio.sleep(max(0.0, interval - (time.perf_counter() - started)))
        writer.close()

    await asyncio.gather(*(one_client(interval * i / clients) for i in range(clients)))
    return latencies


def get_latency(kind: str, workdir: Path, clients: int, per_client: int, api_workers: int, interval: float) -> dict:
    with Deployment(kind, workdir, api_workers=api_workers) as stack, \
            httpx.Client(base_url=stack.url, timeout=60) as client:
        plan_id = post(client, MESHES / "eth_hoa_hakanaia.stl")
        wait_for_status(client, plan_id)
        path = f"/plans/{plan_id}"
        asyncio.run(_poll("127.0.0.1", stack.port, path, clients, 3, 0))      # warm up
        started = time.perf_counter()
        lat = asyncio.run(_poll("127.0.0.1", stack.port, path, clients, per_client, interval))
        wall = time.perf_counter() - started
    q = statistics.quantiles(lat, n=100)
    return {"kind": kind, "api_workers": api_workers, "requests": len(lat), "clients": clients, "interval": interval,
            "p50_ms": q[49] * 1000, "p99_ms": q[98] * 1000, "rps": len(lat) / wall}


def throughput(kind: str, workdir: Path, workers: int, plans: int) -> dict:
    mesh = MESHES / "eth_hoa_hakanaia.stl"
    with Deployment(kind, workdir, workers=workers) as stack, httpx.Client(base_url=stack.url, timeout=60) as client:
        for plan_id in [post(client, mesh) for _ in range(workers)]:     # warm every worker's child
            wait_for_status(client, plan_id)
        started = time.perf_counter()
        ids = [post(client, mesh) for _ in range(plans)]
        for plan_id in ids:
            assert wait_for_status(client, plan_id, timeout=600, interval=0.05)["status"] == "succeeded"
        wall = time.perf_counter() - started
    return {"kind": kind, "workers": workers, "plans": plans, "seconds": wall, "per_minute": plans * 60 / wall}


def produced_by(module: str, argv: list[str] | None) -> str:
    """A results page's first words: the command (with its arguments), when, and on how many CPUs."""
    extra = " ".join(argv if argv is not None else sys.argv[1:])
    return (f"Produced by `.venv/bin/python -m {module}{' ' + extra if extra else ''}` on "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} CPUs, "
            f"Python {sys.version.split()[0]}")


def write_results(path: Path, lines: list[str]) -> None:
    """A results page: written to `path` and printed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print("\n".join(lines))


def yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed plans per deployment for the overhead")
    parser.add_argument("--clients", type=int, default=100)
    parser.add_argument("--per-client", type=int, default=50, help="GETs per client")
    parser.add_argument("--poll-interval", type=float, default=0.25, help="seconds between a polling client's GETs")
    parser.add_argument("--plans", type=int, default=12, help="plans submitted for the throughput figure")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="svc-bench-") as tmp:
        workdir = Path(tmp)
        over = [overhead(kind, workdir, args.runs) for kind in ("embedded", "distributed")]
        lat = [get_latency(kind, workdir, args.clients, args.per_client, w, interval)
               for interval in (0.0, args.poll_interval)
               for kind, w in (("distributed", 1), ("distributed", 2), ("embedded", 1))]
        tput = [throughput("distributed", workdir, w, args.plans) for w in (1, 2)]

    lines = [
        "# Planning service benchmark", "",
        f"{produced_by('bench.service_bench', argv)} (`make bench-service`); API, workers, PostgreSQL and Redis on this machine "
        f"(loopback). Load average (1 min) {load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after: other "
        "processes on the machine take CPU from these figures.", "",
        "## Service overhead: POST -> succeeded minus the planner's own time (eth_bigben, target <= 0.3 s)", "",
        "Polled every 5 ms; the planner's time is its stats.timings.total. Median of the timed runs after a warm-up plan.", "",
        "| deployment | runs | POST->succeeded | planner | overhead (median) | overhead (max) | target met |",
        "|---|---|---|---|---|---|---|",
        *(f"| {o['kind']} | {o['runs']} | {o['total_median']:.3f} s | {o['planner_median']:.3f} s | "
          f"**{o['overhead_median']:.3f} s** | {o['overhead_max']:.3f} s | {yes(o['overhead_max'] <= 0.3)} |"
          for o in over), "",
        f"## GET /plans/<id> under {args.clients} concurrent clients (target p99 <= 50 ms)", "",
        f"Each client holds one keep-alive connection and sends {args.per_client} GETs of a succeeded plan. "
        "*Closed loop*: the next GET as soon as the last answered (the server saturated: latency is then "
        "clients / throughput, Little's law). *Polling*: one GET every "
        f"{args.poll_interval:g} s per client, as a client waiting for its plan would. Client and server share the CPUs.", "",
        "| load | deployment | uvicorn workers | requests | p50 | p99 | requests/s | target met |",
        "|---|---|---|---|---|---|---|---|",
        *(f"| {'closed loop' if not r['interval'] else 'polling every %g s' % r['interval']} | {r['kind']} | "
          f"{r['api_workers']} | {r['requests']} | {r['p50_ms']:.1f} ms | **{r['p99_ms']:.1f} ms** | "
          f"{r['rps']:.0f} | {yes(r['p99_ms'] <= 50)} |" for r in lat), "",
        "## Plans per minute (eth_hoa_hakanaia, Redis + PostgreSQL)", "",
        "| workers | plans | wall time | plans/minute |", "|---|---|---|---|",
        *(f"| {t['workers']} | {t['plans']} | {t['seconds']:.1f} s | **{t['per_minute']:.1f}** |" for t in tput), "",
    ]
    write_results(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
