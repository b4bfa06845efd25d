"""The rendered resources (JSON bytes) of finished plans, in each API process, so polling a finished plan
costs one primary-key lookup instead of the joined query and the JSON work.

A finished plan's resource never changes (a delivery of a finished plan does nothing; only the lease
holder stores a result), except that DELETE removes it. Each entry is kept with the plan's version, its
status and finished_at, and is served only after the plan's row was read again with that version for
the caller's owner: a DELETE (from any API process) or a change written by a worker shows at once, and
owner isolation is the query's, as without the cache. Active plans (queued, running) are never cached:
their resource changes with progress.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import NamedTuple


class Rendered(NamedTuple):
    """A plan resource's JSON body and its ETag (a digest of the body, computed once)."""
    body: bytes
    etag: str

    @classmethod
    def of(cls, body: bytes) -> "Rendered":
        return cls(body, '"' + hashlib.sha256(body).hexdigest()[:32] + '"')


class ResourceCache:
    """A least-recently-used map plan id -> (version, rendered resource) of at most `size` entries; size 0: off."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict[str, tuple[tuple, Rendered]] = OrderedDict()
        self._lock = threading.Lock()       # the threadpool (PostgreSQL reads) and the event loop share it

    def __contains__(self, plan_id: str) -> bool:
        return plan_id in self._entries

    def get(self, plan_id: str, version: tuple) -> Rendered | None:
        """What is kept for `plan_id` at `version`, else None (an entry of another version is dropped)."""
        with self._lock:
            hit = self._entries.get(plan_id)
            if hit is None:
                return None
            if hit[0] != version:
                del self._entries[plan_id]
                return None
            self._entries.move_to_end(plan_id)
            return hit[1]

    def put(self, plan_id: str, version: tuple, rendered: Rendered) -> None:
        if self.size <= 0:
            return
        with self._lock:
            self._entries[plan_id] = (version, rendered)
            self._entries.move_to_end(plan_id)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)

    def drop(self, plan_id: str) -> None:
        with self._lock:
            self._entries.pop(plan_id, None)
