"""Load benchmark of issue 5 (`.venv/bin/python -m bench.load_bench`): writes bench/results/load.md.

On a real stack (uvicorn, 2 Celery workers, PostgreSQL and Redis on this machine, loopback only):
1. 200 concurrent clients GET /plans/<id> of a succeeded plan (a bounded number of times each);
2. 50 concurrent clients POST a small mesh each (its own Idempotency-Key), a client answered 429/503
   waits Retry-After and tries again (at most 5 times);
then every accepted plan is polled to its end. Checked: every request answered (2xx, or 429/503 with
Retry-After; no connection error, no other status), every accepted plan succeeded, the database holds
exactly one plan per POST client (none lost, none duplicated) and each was planned exactly once (the
workers' logs). Rate limits are the defaults (50/s, burst 200 per key or address: all clients here
share one address, so some GETs are answered 429). Not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import psycopg

from bench.service_bench import MESHES, Deployment, produced_by, write_results
from spiral_inspect.service_stack import wait_for_status

RESULTS = Path(__file__).resolve().parent / "results" / "load.md"
SMALL = MESHES / "eth_hoa_hakanaia.stl"
RETRIES = 5


async def get_storm(host: str, port: int, path: str, clients: int, per_client: int) -> dict:
    """`clients` keep-alive connections opened at once, each sending `per_client` GETs back to back. A bare
    HTTP/1.1 client (as bench.service_bench's), so the client's own cost stays small next to the server's."""
    statuses: collections.Counter = collections.Counter()
    errors: list[str] = []
    latencies: list[float] = []
    missing_retry_after = 0
    request = f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()
    start = asyncio.Event()

    async def one():
        nonlocal missing_retry_after
        try:
            reader, writer = await asyncio.open_connection(host, port)
        except OSError as exc:
            errors.append(f"connect: {exc}")
            return
        await start.wait()
        try:
            for _ in range(per_client):
                t = time.perf_counter()
                writer.write(request)
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 60)
                status = int(head.split(b" ", 2)[1])
                headers = {k.strip().lower(): v.strip() for k, v in
                           (line.split(b":", 1) for line in head.split(b"\r\n")[1:] if b":" in line)}
                await reader.readexactly(int(headers.get(b"content-length", b"0")))
                latencies.append(time.perf_counter() - t)
                statuses[status] += 1
                if status in (429, 503) and b"retry-after" not in headers:
                    missing_retry_after += 1
        except (OSError, asyncio.IncompleteReadError, asyncio.TimeoutError) as exc:
            errors.append(f"{exc.__class__.__name__}: {exc}")
        finally:
            writer.close()

    tasks = [asyncio.create_task(one()) for _ in range(clients)]
    await asyncio.sleep(0.5)         # every connection open before the first GET
    t0 = time.perf_counter()
    start.set()
    await asyncio.gather(*tasks)
    wall = time.perf_counter() - t0
    q = statistics.quantiles(latencies, n=100) if len(latencies) > 1 else [0] * 99
    return {"clients": clients, "requests": clients * per_client, "statuses": dict(statuses), "errors": errors,
            "missing_retry_after": missing_retry_after, "p50_ms": q[49] * 1000, "p95_ms": q[94] * 1000,
            "p99_ms": q[98] * 1000,
            "wall": wall, "rps": len(latencies) / wall if wall else 0}


async def post_storm(url: str, clients: int) -> dict:
    data = SMALL.read_bytes()
    statuses: collections.Counter = collections.Counter()
    errors: list[str] = []
    accepted: dict[int, str] = {}
    missing_retry_after = 0
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as client:
        start = asyncio.Event()

        async def one(i: int):
            nonlocal missing_retry_after
            await start.wait()
            key = f"load-{uuid.uuid4()}"
            for _ in range(RETRIES):
                try:
                    r = await client.post("/plans", files={"mesh": (SMALL.name, data)},
                                          data={"params": f'{{"view_distance": {10 + i % 5}}}'},
                                          headers={"Idempotency-Key": key})
                except httpx.HTTPError as exc:
                    errors.append(f"{exc.__class__.__name__}: {exc}")
                    return
                statuses[r.status_code] += 1
                if r.status_code == 202:
                    accepted[i] = r.json()["id"]
                    return
                if r.status_code in (429, 503):
                    if "retry-after" not in r.headers:
                        missing_retry_after += 1
                        return
                    await asyncio.sleep(float(r.headers["retry-after"]))
                    continue
                errors.append(f"HTTP {r.status_code}: {r.text[:200]}")
                return

        tasks = [asyncio.create_task(one(i)) for i in range(clients)]
        await asyncio.sleep(0.2)
        t0 = time.perf_counter()
        start.set()
        await asyncio.gather(*tasks)
        wall = time.perf_counter() - t0
    return {"clients": clients, "statuses": dict(statuses), "errors": errors, "accepted": accepted,
            "missing_retry_after": missing_retry_after, "wall": wall}


def count_rows(database_url: str) -> int:
    url = database_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(url) as conn:
        return conn.execute("SELECT count(*) FROM plans").fetchone()[0]


def run(workdir: Path, get_clients: int, per_client: int, post_clients: int, workers: int,
        rate_limit: str | None) -> dict:
    with Deployment("distributed", workdir, workers=workers, rate_limit=rate_limit) as stack, \
            httpx.Client(base_url=stack.url, timeout=60) as client:
        seed = client.post("/plans", files={"mesh": (SMALL.name, SMALL.read_bytes())}).json()["id"]
        assert wait_for_status(client, seed)["status"] == "succeeded"
        gets = asyncio.run(get_storm("127.0.0.1", stack.port, f"/plans/{seed}", get_clients, per_client))
        time.sleep(5)      # let the GET storm's token bucket refill: the POSTs are measured on their own
        posts = asyncio.run(post_storm(stack.url, post_clients))
        t0 = time.perf_counter()
        ends = collections.Counter()
        for plan_id in posts["accepted"].values():
            ends[wait_for_status(client, plan_id, timeout=900, interval=0.25)["status"]] += 1
        drain = time.perf_counter() - t0 + posts["wall"]
        rows = count_rows(stack.env["DATABASE_URL"])
        logs = "".join(stack.log(f"worker{i}") for i in range(len(stack.workers)))
        planned = collections.Counter(line.split("plan ", 1)[1].split()[0] for line in logs.splitlines()
                                      if "spiral_inspect.worker: plan " in line and "s (planner)" in line)
    ids = list(posts["accepted"].values())
    return {"gets": gets, "posts": posts, "ends": dict(ends), "drain": drain, "rows": rows, "ids": ids,
            "distinct": len(set(ids)), "planned_once": all(planned[i] == 1 for i in ids),
            "planned_max": max((planned[i] for i in ids), default=0), "workers": workers}


def report(r: dict, args, label: str) -> tuple[bool, list[str]]:
    g, p = r["gets"], r["posts"]
    answered_g = sum(g["statuses"].values())
    ok_statuses_g = set(g["statuses"]) <= {200, 429, 503}
    every_ok = (answered_g == g["requests"] and not g["errors"] and not p["errors"] and ok_statuses_g
                and not g["missing_retry_after"]
                and not p["missing_retry_after"] and len(p["accepted"]) == args.post_clients
                and r["ends"] == {"succeeded": args.post_clients} and r["distinct"] == args.post_clients
                and r["rows"] == args.post_clients + 1 and r["planned_once"])
    lines = [
        f"## {label}", "",
        f"**All checks met: {'yes' if every_ok else 'NO'}**", "",
        f"### {g['clients']} concurrent GET /plans/<id>", "",
        f"Each client opens one keep-alive connection, then all send {args.per_client} GETs back to back "
        "(closed loop: latency is then about clients / throughput).", "",
        "| requests | answered | statuses | connection errors | 429/503 without Retry-After | p50 | p99 | requests/s |",
        "|---|---|---|---|---|---|---|---|",
        f"| {g['requests']} | {answered_g} | {g['statuses']} | {len(g['errors'])} | {g['missing_retry_after']} | "
        f"{g['p50_ms']:.0f} ms | {g['p99_ms']:.0f} ms | {g['rps']:.0f} |", "",
        f"### {p['clients']} concurrent POST /plans (eth_hoa_hakanaia, 11 kB), then every plan to its end", "",
        f"A client answered 429 or 503 waits Retry-After and posts again with the same Idempotency-Key (at most "
        f"{RETRIES} tries).", "",
        "| clients | accepted | answers (all tries) | errors | plans ended | distinct ids | plan rows (with 1 seed) "
        "| each planned once | POST to last plan done |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {p['clients']} | {len(p['accepted'])} | {p['statuses']} | {len(p['errors'])} | {r['ends']} | "
        f"{r['distinct']} | {r['rows']} | {'yes' if r['planned_once'] else 'no (max %d)' % r['planned_max']} | "
        f"{r['drain']:.1f} s |", "",
    ]
    if g["errors"] or p["errors"]:
        lines += ["Errors (first 5):", "", *(f"- {e}" for e in (g["errors"] + p["errors"])[:5]), ""]
    return every_ok, lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--get-clients", type=int, default=200)
    parser.add_argument("--per-client", type=int, default=10, help="GETs per GET client")
    parser.add_argument("--post-clients", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    sections, all_ok = [], True
    for label, limit in (("Default rate limit (50/s, burst 200; every client here shares one address)", None),
                         ("Rate limit off (RATE_LIMIT_PER_S=0): what the server itself answers", "0")):
        with tempfile.TemporaryDirectory(prefix="load-bench-") as tmp:
            r = run(Path(tmp), args.get_clients, args.per_client, args.post_clients, args.workers, limit)
        ok, lines = report(r, args, label)
        all_ok &= ok
        sections += lines
    lines = [
        "# Load: concurrent GETs and POSTs (issue 5)", "",
        f"{produced_by('bench.load_bench', argv)}; one uvicorn, "
        f"{args.workers} Celery workers, PostgreSQL and Redis on this machine (loopback). Load average (1 min) "
        f"{load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after: other jobs share this machine's CPUs.", "",
        "Checked in each run: every request answered (2xx, or 429/503 with Retry-After; no connection error), every "
        "accepted plan succeeded, one plan row per POST client (none lost or doubled), each planned once "
        "(the workers' logs).", "",
        f"**All checks met in both runs: {'yes' if all_ok else 'NO'}**", "",
        *sections,
    ]
    write_results(args.out, lines)
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
