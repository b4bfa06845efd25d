"""Shared fixtures: the real meshes in ../shared/meshes and the synthetic structures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("SPIRAL_SHARED", REPO.parent / "shared"))
MESHES = SHARED / "meshes"


def shared_meshes() -> list[Path]:
    found = sorted(MESHES.glob("*.stl"))
    return found


@pytest.fixture(scope="session")
def meshes_dir() -> Path:
    if not MESHES.is_dir() or not shared_meshes():
        # never a silent skip: the integration tests are the point of the suite
        pytest.fail(f"the shared meshes are missing: expected them in {MESHES} (set SPIRAL_SHARED)")
    return MESHES
