"""A fixed workload that does not depend on the planner's code, timed the same way on every run of the
benchmarks, so that results of different days (this machine's speed has varied about 5x between
sessions) can be related: divide a stage time by the reference of its run before comparing.

    .venv/bin/python -m bench.machine_reference     prints one JSON line (median seconds of 5 runs)
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np
import trimesh
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh


def _time(fn, repeats: int = 5) -> float:
    fn()  # warm-up
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t)
    return round(statistics.median(runs), 4)


def reference() -> dict:
    rng = np.random.default_rng(0)
    data = rng.random(8_000_000)
    a = rng.random((1000, 1000))
    sphere = trimesh.creation.icosphere(subdivisions=6)   # 81,920 triangles
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=sphere.vertices.astype(np.float32), indices=sphere.faces.astype(np.int32))
    origins = (rng.random((2_000_000, 3)) * 4 - 2).astype(np.float32)
    dirs = rng.normal(size=(2_000_000, 3))
    dirs = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)

    def python_loop():
        total = 0
        for i in range(4_000_000):
            total += i * i
        return total

    return {
        "numpy_s": _time(lambda: (np.sort(data), a @ a)),
        "python_s": _time(python_loop),
        "embree_2m_rays_s": _time(lambda: scene.run(origins, dirs, query="DISTANCE")),
    }


if __name__ == "__main__":
    print(json.dumps(reference()))
