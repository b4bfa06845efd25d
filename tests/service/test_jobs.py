"""Job behaviour with real workers: cancel by DELETE, worker crashes, time limits, a dead broker."""

from __future__ import annotations

import os
import signal
import subprocess
import time
import uuid

import httpx
import psycopg
import pytest
import redis

from spiral_inspect.service_stack import ServiceStack, free_port, wait_for_status

from .conftest import PG_ADMIN, RUN, TEST_SETTINGS, assert_error, embedded_stack, mesh_path, post_mesh, start_stack

pytestmark = pytest.mark.services   # every test here starts a stack or a server of its own

# a plan that runs for seconds (about 6 s here), so the tests can act while it is running
LONG = "osrf_water_tower.stl"


def wait_running(client: httpx.Client, plan_id: str) -> dict:
    return wait_for_status(client, plan_id, statuses=("running", "succeeded", "failed"), interval=0.02)


def pool_children(worker: subprocess.Popen) -> list[int]:
    return pool_children_of(worker.pid)


def worker_logs(stack: ServiceStack) -> str:
    """The logs of every worker the stack started (other tests kill and replace workers of the shared stack)."""
    return "".join(stack.log(f"worker{i}") for i in range(len(stack.workers)))


def test_delete_cancels_a_running_plan(distributed, api):
    plan_id = post_mesh(api, mesh_path(LONG)).json()["id"]
    assert wait_running(api, plan_id)["status"] == "running"
    assert api.delete(f"/plans/{plan_id}").status_code == 204
    assert_error(api.get(f"/plans/{plan_id}"), 404, "plan_not_found")
    deadline = time.monotonic() + 60
    while f"plan {plan_id} was canceled" not in worker_logs(distributed):
        assert time.monotonic() < deadline, worker_logs(distributed)[-3000:]
        time.sleep(0.1)
    # the worker goes on with the next plan, and nothing of the deleted one came back
    after = post_mesh(api, mesh_path("eth_hoa_hakanaia.stl")).json()["id"]
    assert wait_for_status(api, after)["status"] == "succeeded"
    assert_error(api.get(f"/plans/{plan_id}"), 404, "plan_not_found")


@pytest.mark.slow
def test_a_killed_worker_process_hands_the_plan_back(distributed, api):
    """acks_late + reject_on_worker_lost: the plan is redelivered and planned again."""
    plan_id = post_mesh(api, mesh_path(LONG)).json()["id"]
    assert wait_running(api, plan_id)["status"] == "running"
    children = [pid for worker in distributed.workers if worker.poll() is None for pid in pool_children(worker)]
    assert children
    for pid in children:
        os.kill(pid, signal.SIGKILL)
    done = wait_for_status(api, plan_id)
    assert done["status"] == "succeeded", done
    assert done["error"] is None


@pytest.mark.slow
def test_soft_time_limit_ends_in_failed(tmp_path):
    """Past the soft limit the planning child is killed wherever it is, and the worker takes the next
    plan at once: the plan posted after the timed-out one ends too (failed at the limit as well)."""
    stack = start_stack("limits", {"DATABASE_URL": f"sqlite:///{tmp_path}/l.sqlite3",
                                   "BROKER_URL": f"filesystem://{tmp_path}/broker",
                                   "PLAN_SOFT_TIME_LIMIT_S": "0.3", "PLAN_HARD_TIME_LIMIT_S": "60"}, tmp_path)
    try:
        with httpx.Client(base_url=stack.url, timeout=30) as client:
            plan_id = post_mesh(client, mesh_path(LONG)).json()["id"]
            after = post_mesh(client, mesh_path(LONG)).json()["id"]
            done = wait_for_status(client, plan_id, timeout=60)
            assert done["status"] == "failed", done
            assert done["error"] == {"code": "time_limit_exceeded", "details": {"limit_s": 0.3},
                                     "message": "planning took longer than the time limit of 0.3 s"}
            # the worker went on with the next plan, which hit the same limit
            assert wait_for_status(client, after, timeout=60)["error"]["code"] == "time_limit_exceeded"
    finally:
        stack.stop()


# a plan whose planner spends its first minute in one C call (the occupancy grid's ray casting at
# 34 M voxels), with no progress report the old cancellation could act on; over the default work
# bound (MAX_PLAN_COST), so the test's stack raises it
BUSY = {"voxel_size": 0.03}
CANCELED_WITHIN_S = 10     # the DELETE to the next plan running, on a slow, shared machine


@pytest.mark.slow
def test_delete_stops_a_planner_busy_in_a_long_c_call(tmp_path):
    with embedded_stack("busy", tmp_path, MAX_PLAN_COST="1e10") as (stack, api):
        _delete_while_busy(stack, api)


def _delete_while_busy(stack: ServiceStack, api: httpx.Client) -> None:
    response = post_mesh(api, mesh_path(LONG), BUSY)
    assert response.status_code == 202, response.text
    busy = response.json()["id"]
    assert wait_running(api, busy)["status"] == "running"
    deadline = time.monotonic() + 60
    while api.get(f"/plans/{busy}").json()["progress"]["stage"] != "load":    # inside the occupancy stage
        assert time.monotonic() < deadline
        time.sleep(0.05)
    planners = [pid for worker in stack.workers if worker.poll() is None for pid in planning_children(worker)]
    nxt = post_mesh(api, mesh_path("eth_hoa_hakanaia.stl")).json()["id"]
    t_delete = time.monotonic()
    assert api.delete(f"/plans/{busy}").status_code == 204
    # the worker takes the next plan within seconds, not at the busy one's next progress report
    assert wait_running(api, nxt)["status"] in ("running", "succeeded")
    assert time.monotonic() - t_delete < CANCELED_WITHIN_S
    # it was the planning child of the pool process that was busy, and it is gone (reaped, no zombie)
    assert len(planners) == 1, planners
    assert not any(os.path.exists(f"/proc/{pid}") and _state(pid) != "Z" for pid in planners)
    assert wait_for_status(api, nxt)["status"] == "succeeded"
    assert_error(api.get(f"/plans/{busy}"), 404, "plan_not_found")
    assert f"plan {busy} was canceled while running" in worker_logs(stack)


def planning_children(worker: subprocess.Popen) -> list[int]:
    """The planning children of a worker's pool processes."""
    return [child for pid in pool_children(worker) for child in pool_children_of(pid)]


def pool_children_of(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as fh:
        return [int(p) for p in fh.read().split()]


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return "gone"


@pytest.mark.slow
def test_broker_down(tmp_path, pg_database):
    """Redis unreachable: /ready says so, POST answers 503 and stores nothing, reads still work."""
    stack = ServiceStack({"DATABASE_URL": pg_database, "BROKER_URL": f"redis://127.0.0.1:{free_port()}/0"},
                         tmp_path, workers=0, name="nobroker")
    try:
        stack.start(ready_path="/health")
        with httpx.Client(base_url=stack.url, timeout=30) as client:
            ready = assert_error(client.get("/ready"), 503, "not_ready")
            assert ready["details"]["database"] == "ok" and ready["details"]["broker"].startswith("unavailable")
            before = client.get("/plans", params={"limit": 100}).json()["items"]
            assert_error(post_mesh(client, mesh_path("eth_hoa_hakanaia.stl")), 503, "broker_unavailable")
            assert client.get("/plans", params={"limit": 100}).json()["items"] == before
    finally:
        stack.stop()


@pytest.mark.slow
def test_database_down(tmp_path, redis_url):
    """PostgreSQL gone after start: 503 database_unavailable with the one error shape, no traceback."""
    name = f"svc_down_{RUN}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    stack = ServiceStack({"DATABASE_URL": f"postgresql://postgres@127.0.0.1:5432/{name}", "BROKER_URL": redis_url},
                         tmp_path, workers=0, name="nodb")
    try:
        stack.start()
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE "{name}" WITH (FORCE)')
        with httpx.Client(base_url=stack.url, timeout=30) as client:
            assert_error(client.get("/plans"), 503, "database_unavailable")
            assert_error(client.get(f"/plans/{uuid.uuid4()}"), 503, "database_unavailable")
            ready = assert_error(client.get("/ready"), 503, "not_ready")
            assert ready["details"]["database"].startswith("unavailable") and ready["details"]["broker"] == "ok"
            assert client.get("/health").status_code == 200
    finally:
        stack.stop()
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def start_redis(port: int, logdir) -> subprocess.Popen:
    proc = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                             "--appendonly", "no"], stdout=open(logdir / f"redis-{port}.log", "w"),
                            stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 10
    while True:
        try:
            redis.Redis(port=port, socket_connect_timeout=1).ping()
            return proc
        except redis.ConnectionError:
            assert time.monotonic() < deadline and proc.poll() is None, "private redis-server did not start"
            time.sleep(0.05)


@pytest.mark.slow
def test_a_broker_outage_mid_plan(tmp_path):
    """A Redis of this test's own goes away while a plan runs: the plan is still stored, the API
    refuses new plans with 503, and when Redis is back the worker takes plans again."""
    port = free_port()
    broker = start_redis(port, tmp_path)
    stack = ServiceStack({**TEST_SETTINGS, "DATABASE_URL": f"sqlite:///{tmp_path}/o.sqlite3",
                          "BROKER_URL": f"redis://127.0.0.1:{port}/0"}, tmp_path, name="outage")
    try:
        stack.start()
        with httpx.Client(base_url=stack.url, timeout=30) as client:
            plan_id = post_mesh(client, mesh_path(LONG)).json()["id"]
            assert wait_running(client, plan_id)["status"] == "running"
            broker.terminate()
            broker.wait(10)
            seen = []
            while (resource := client.get(f"/plans/{plan_id}").json())["status"] == "running":
                seen.append(resource["progress"])
                time.sleep(0.02)
            assert resource["status"] == "succeeded"
            # progress went on through the planner's stages while Redis was gone: the worker writes it to
            # the database, and a stale report would show one stage only (the worker never lets the
            # percent go back, so its order says nothing)
            stages = {p["stage"] for p in seen if 0 < p["percent"] < 100} - {"queued", "starting"}
            assert len(stages) >= 2, seen
            assert assert_error(client.get("/ready"), 503, "not_ready")["details"]["database"] == "ok"
            assert_error(post_mesh(client, mesh_path("eth_hoa_hakanaia.stl")), 503, "broker_unavailable")

            broker = start_redis(port, tmp_path)
            deadline = time.monotonic() + 30
            while client.get("/ready").status_code != 200:
                assert time.monotonic() < deadline
                time.sleep(0.1)
            after = post_mesh(client, mesh_path("eth_hoa_hakanaia.stl"))
            assert after.status_code == 202, after.text
            assert wait_for_status(client, after.json()["id"], timeout=90)["status"] == "succeeded"
    finally:
        stack.stop()
        broker.terminate()
        broker.wait(10)
