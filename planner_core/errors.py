"""Errors the planner raises. Each carries a stable machine code and a message that says what to fix."""

from __future__ import annotations


class PlannerError(Exception):
    """Base class: `code` is stable (clients switch on it), `message` is for people."""

    code = "planner_error"

    def __init__(self, message: str, code: str | None = None, details: dict | None = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.details = details or {}

    def to_dict(self) -> dict:
        out = {"code": self.code, "message": self.message}
        if self.details:
            out["details"] = self.details
        return out


class InputError(PlannerError):
    """The mesh or the parameters are unusable: the caller must change them (CLI exit 2, HTTP 4xx)."""

    code = "invalid_input"


class MeshError(InputError):
    """The mesh file cannot be planned on (unparsable, empty, degenerate, too large)."""

    code = "invalid_mesh"


class PlanningFailed(PlannerError):
    """Valid input, but no safe plan could be made (CLI exit 3)."""

    code = "planning_failed"
