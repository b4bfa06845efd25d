"""The routes' dependencies, as `Annotated` types: the service's parts (made once, by api.app's lifespan,
and kept on `app.state`), the database, the caller and its rate limit.

They are `async` so FastAPI calls them on the event loop (a plain `def` dependency costs a threadpool hop
per request, and polling a plan is the hot path).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from storage import Database, Settings

from .auth import Caller, authenticate
from .meshcheck import MeshChecker
from .queue import PlanQueue


def from_state(name: str):
    """A dependency giving `app.state.<name>`, one of the parts create_app and its lifespan made."""
    async def dependency(request: Request):
        return getattr(request.app.state, name)

    dependency.__name__ = f"get_{name}"
    return dependency


SettingsDep = Annotated[Settings, Depends(from_state("settings"))]
# the database: `read()` gives a connection for queries, `write()` a session for a transaction
DatabaseDep = Annotated[Database, Depends(from_state("db"))]
QueueDep = Annotated[PlanQueue, Depends(from_state("queue"))]
MeshCheckerDep = Annotated[MeshChecker, Depends(from_state("mesh_checker"))]


async def current_caller(request: Request) -> Caller:
    """The caller of a /plans* route: 401 without a valid key (where keys are needed), 429 over its rate or
    past its address's failed authentications. It reads the keys and the limiters off `app.state` itself:
    every request has a caller, and each dependency FastAPI solves adds to every request's cost."""
    state = request.app.state
    return await authenticate(request, state.keys, state.limiter, state.failure_limiter)


CallerDep = Annotated[Caller, Depends(current_caller)]
