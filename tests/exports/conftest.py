"""Hand-made plan documents (spiral-inspect/plan@1) for the export tests: small enough to check by hand."""

from __future__ import annotations

import copy
import math

import pytest

S = 1 / math.sqrt(2)

# around a 10 m x 10 m x 30 m box standing on z = 0 at the mesh origin
VIEWPOINTS = [
    {"index": 0, "position": [20.0, 0.0, 10.0], "direction": [-1.0, 0.0, 0.0], "curve": 0},   # due east, looks west
    {"index": 1, "position": [0.0, 20.0, 10.0], "direction": [0.0, -1.0, 0.0], "curve": 0},   # due north, looks south
    {"index": 2, "position": [0.0, 0.0, 45.0], "direction": [0.0, 0.0, -1.0], "curve": 0},    # above, looks down
    {"index": 3, "position": [-20.0, 0.0, 25.0], "direction": [S, 0.0, -S], "curve": 0},      # west, looks east and down 45
]
PATH = [
    [20.0, 0.0, 10.0],     # viewpoint 0
    [15.0, 15.0, 10.0],    # detour
    [0.0, 20.0, 10.0],     # viewpoint 1
    [0.0, 20.0, 45.0],     # connection: straight up
    [0.0, 0.0, 45.0],      # viewpoint 2
    [-20.0, 0.0, 25.0],    # viewpoint 3
]
PATH_VIEWPOINTS = [0, None, 1, None, 2, 3]

ORIGINS = {
    "ellipsoid": {"lat": 47.3769, "lon": 8.5417, "alt": 450.0, "alt_datum": "ellipsoid"},
    "egm96": {"lat": 37.7749, "lon": -122.4194, "alt": 12.0, "alt_datum": "egm96"},
}


def make_doc(origin: dict | None = None, heading_deg: float = 0.0, **params) -> dict:
    p = {"units": "m", "scale": 1.0, "up_axis": "z", "view_distance": 20.0, "safe_distance": 2.0,
         "heading_deg": heading_deg, "ground_z": 0.0}
    if origin is not None:
        p["origin"] = dict(origin)
    p.update(params)
    return {
        "schema": "spiral-inspect/plan@1",
        "units": "m",
        "params": p,
        "mesh": {"triangles": 12, "watertight": True, "bounds": [[-5.0, -5.0, 0.0], [5.0, 5.0, 30.0]], "sha256": "0" * 64},
        "skeleton": {"curves": [[[0.0, 0.0, 0.0], [0.0, 0.0, 30.0]]], "primary": 0},
        "viewpoints": copy.deepcopy(VIEWPOINTS),
        "path": copy.deepcopy(PATH),
        "path_viewpoints": list(PATH_VIEWPOINTS),
        "stats": {},
    }


def with_two_sorties(doc: dict) -> dict:
    """The same path flown as two sorties from the take-off point (20, 0, 0), straight transits."""
    to = [20.0, 0.0, 0.0]
    doc = copy.deepcopy(doc)
    doc["params"]["takeoff"] = to
    doc["sorties"] = [
        {"index": 0, "path_range": [0, 3], "waypoints": 4, "photos": 2,
         "transit_in": [to, [20.0, 0.0, 10.0]], "transit_out": [[0.0, 20.0, 10.0], [20.0, 20.0, 10.0], to]},
        {"index": 1, "path_range": [3, 6], "waypoints": 5, "photos": 2,
         "transit_in": [to, [20.0, 0.0, 45.0], [0.0, 20.0, 45.0]], "transit_out": [[-20.0, 0.0, 25.0], [20.0, 0.0, 25.0], to]},
    ]
    return doc


@pytest.fixture(params=sorted(ORIGINS))
def datum(request) -> str:
    return request.param


@pytest.fixture
def geo_doc(datum) -> dict:
    # a rotated mesh frame so that the round trips check the rotation too
    return make_doc(ORIGINS[datum], heading_deg=30.0)
