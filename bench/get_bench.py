"""GET throughput of issue 14 (`.venv/bin/python -m bench.get_bench`): writes bench/results/get.md.

GET /plans/<id> of a succeeded plan by 100 and 200 concurrent keep-alive clients (closed loop: each sends
its next GET when the last is answered), on the embedded default (SQLite + filesystem broker) and on
PostgreSQL + Redis, the per-client rate limit off (RATE_LIMIT_PER_S=0). requests/s, p50, p95, p99, and the
CPU the client and the server (every API process) spent, so one can see the client is not the bottleneck.

The machine is shared and noisy: every configuration is run `--repeats` times, interleaved (one round
runs each configuration once), and the medians are reported. `--base REV` runs the same rounds on the code
of another commit (a git worktree in a temporary folder), so before and after are measured in one run.
Not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil
import uvloop

from bench.load_bench import SMALL, get_storm
from bench.machine_reference import reference
from bench.service_bench import Deployment, produced_by, write_results
from spiral_inspect.service_stack import REPO, wait_for_status

RESULTS = REPO / "bench" / "results" / "get.md"


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process and its children (uvicorn's worker processes)."""
    procs = [psutil.Process(pid)]
    procs += procs[0].children(recursive=True)
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def client_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


# wrk's summary as JSON: requests, seconds, latency percentiles (microseconds), non-2xx/3xx and socket errors
WRK_REPORT = """done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format('\\nJSON {"requests": %d, "us": %d, "p50": %d, "p95": %d, "p99": %d, "bad_status": %d, '
    .. '"socket_errors": %d}\\n', summary.requests, summary.duration, latency:percentile(50),
    latency:percentile(95), latency:percentile(99), e.status, e.connect + e.read + e.write + e.timeout))
end
"""


def wrk_storm(port: int, path: str, clients: int, seconds: float) -> dict:
    """`clients` keep-alive HTTP/1.1 connections of wrk (one thread) for `seconds`. wrk, not `ab -k`: ab
    sends HTTP/1.0, which uvicorn never keeps alive, so ab measures a new connection per request."""
    with tempfile.NamedTemporaryFile("w", suffix=".lua") as script:
        script.write(WRK_REPORT)
        script.flush()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run(["wrk", "-t1", f"-c{clients}", f"-d{seconds}s", "-s", script.name,
                              f"http://127.0.0.1:{port}{path}"], capture_output=True, text=True, check=True).stdout
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    w = json.loads(out.rsplit("JSON ", 1)[1])
    return {"requests": w["requests"], "rps": w["requests"] / (w["us"] / 1e6), "p50_ms": w["p50"] / 1000,
            "p95_ms": w["p95"] / 1000, "p99_ms": w["p99"] / 1000, "statuses": {"not 2xx/3xx": w["bad_status"]},
            "socket_errors": w["socket_errors"], "not_ok": w["bad_status"] + w["socket_errors"],
            "client_cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)}


def storm(port: int, path: str, clients: int, per_client: int, api_pid: int, client: str = "python") -> dict:
    server0, client0 = cpu_seconds(api_pid), client_cpu()
    if client == "wrk":
        r = wrk_storm(port, path, clients, seconds=max(3.0, per_client * clients / 1000))
        r["server_cpu_s"] = cpu_seconds(api_pid) - server0
        return r
    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        r = runner.run(get_storm("127.0.0.1", port, path, clients, per_client))
    r["server_cpu_s"], r["client_cpu_s"] = cpu_seconds(api_pid) - server0, client_cpu() - client0
    r["not_ok"] = r["requests"] - r["statuses"].get(200, 0)      # other statuses and connection errors
    return r


class Config:
    """One deployment of one code version with a number of API processes. Its stack runs only during its
    rounds: one stack at a time, so the stacks neither share the CPUs nor PostgreSQL's connections."""

    def __init__(self, label: str, kind: str, api_workers: int, repo: Path, workdir: Path):
        self.label, self.kind, self.api_workers, self.repo = label, kind, api_workers, repo
        # no space in the folder: it goes into the filesystem broker's URL
        self.folder = workdir / f"{label.split()[0]}-{kind}-{api_workers}"
        self.runs: dict[int, list[dict]] = {}

    def round(self, clients: list[int], per_client: int, client: str) -> None:
        with Deployment(self.kind, self.folder, api_workers=self.api_workers, repo=self.repo) as stack:
            with httpx.Client(base_url=stack.url, timeout=60) as client:
                r = client.post("/plans", files={"mesh": (SMALL.name, SMALL.read_bytes())})
                path = r.raise_for_status().headers["location"]
                assert wait_for_status(client, r.json()["id"], timeout=300)["status"] == "succeeded"
            storm(stack.port, path, max(clients), 5, stack.api.pid)     # warm every connection path
            for n in clients:
                self.runs.setdefault(n, []).append(storm(stack.port, path, n, per_client, stack.api.pid, client))


def worktree(rev: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(where), rev], check=True,
                   capture_output=True)
    return where


def median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def table(configs: list[Config]) -> list[str]:
    lines = ["| code | deployment | API processes | clients | runs | requests/s | p50 | p95 | p99 | "
             "server CPU / client CPU | not 200 | p99 < 100 ms and >= 1,000/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in configs:
        for n, runs in sorted(c.runs.items()):
            rps, p99 = median(runs, "rps"), median(runs, "p99_ms")
            ratio = statistics.median(r["server_cpu_s"] / max(r["client_cpu_s"], 1e-6) for r in runs)
            met = "yes" if (rps >= 1000 and p99 < 100) else "no"
            lines.append(f"| {c.label} | {c.kind} | {c.api_workers} | {n} | {len(runs)} | **{rps:.0f}** "
                         f"({min(r['rps'] for r in runs):.0f}-{max(r['rps'] for r in runs):.0f}) | "
                         f"{median(runs, 'p50_ms'):.0f} ms | {median(runs, 'p95_ms'):.0f} ms | **{p99:.0f} ms** | "
                         f"{ratio:.1f}x | {sum(r['not_ok'] for r in runs)} | {met if n == 100 else '-'} |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, nargs="+", default=[100, 200])
    parser.add_argument("--per-client", type=int, default=30, help="GETs per client in one run")
    parser.add_argument("--repeats", type=int, default=3, help="rounds (each configuration once per round)")
    parser.add_argument("--deployments", nargs="+", default=["embedded", "distributed"])
    parser.add_argument("--api-workers", type=int, nargs="+", default=[1, 2], help="API process counts to measure")
    parser.add_argument("--client", choices=["python", "wrk"], default="python",
                        help="the load: this module's asyncio client (closed loop, --per-client GETs each) or wrk "
                             "(Debian package wrk; for --per-client x clients / 1000 seconds, at least 3)")
    parser.add_argument("--base", help="also measure this commit's code (before/after in one run)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    ref0, load0 = reference(), os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="get-bench-") as tmp:
        tmp = Path(tmp)
        codes = [("this", REPO)]
        if args.base:
            codes.insert(0, (f"base {args.base}", worktree(args.base, tmp / "base")))
        configs = [Config(label, kind, w, repo, tmp) for label, repo in codes for kind in args.deployments
                   for w in args.api_workers]
        try:
            loads = []
            for _ in range(args.repeats):
                for c in configs:
                    c.round(args.clients, args.per_client, args.client)
                loads.append(os.getloadavg()[0])
        finally:
            if args.base:
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tmp / "base")])
    lines = [
        "# GET /plans/<id> throughput (issue 14)", "",
        f"{produced_by('bench.get_bench', argv)}. Load average (1 min) {load0[0]:.1f} before, {', '.join(f'{x:.1f}' for x in loads)} after each round: other "
        f"jobs share this machine's CPUs, so compare rows of this run only. Machine reference "
        f"(bench.machine_reference) at the start: {ref0}.", "",
        (f"Client: wrk (one thread, HTTP/1.1 keep-alive), each client one connection, for "
         f"{max(3.0, args.per_client * max(args.clients) / 1000):.0f} s or so a run. " if args.client == "wrk" else
         f"Closed loop: every client holds one keep-alive connection and sends {args.per_client} GETs back to back; "
         "all clients start at once. ") +
        "Every configuration's stack runs only during its own rounds. Rate limit off (RATE_LIMIT_PER_S=0), one worker per deployment, a succeeded plan "
        "(eth_hoa_hakanaia). Medians of the rounds (requests/s: range in brackets). *server CPU / client CPU*: CPU "
        "seconds of every API process over the benchmark client's (a ratio well above 1 means the client is not what "
        "limits the figures). *not 200*: answers other than 200 and connection errors, summed over the rounds.", "",
        *table(configs), "",
    ]
    write_results(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
