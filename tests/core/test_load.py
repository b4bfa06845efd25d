"""Stage 1: formats, units, up axis, and clear errors for bad meshes."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
import trimesh

from planner_core.errors import MeshError
from planner_core.load import load_mesh
from planner_core.params import PlanParams
from planner_core.synthetic import tower


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box(extents=[2.0, 4.0, 6.0]).apply_translation([0, 0, 3])


@pytest.mark.parametrize("fmt", ["stl", "stl_ascii", "obj", "ply", "off", "glb"])
def test_formats_load_the_same_geometry(box, fmt):
    data = box.export(file_type=fmt) if fmt != "stl_ascii" else \
        trimesh.exchange.stl.export_stl_ascii(box)
    data = data.encode() if isinstance(data, str) else data
    name = "model." + ("stl" if fmt == "stl_ascii" else fmt)
    lm = load_mesh(data, filename=name)
    assert lm.triangles == 12
    assert lm.watertight
    assert np.allclose(lm.surface.bounds, box.bounds, atol=1e-5)


def test_units_scale_and_y_up(box):
    data = box.export(file_type="stl")
    lm = load_mesh(data, PlanParams(units="cm", scale=10.0), filename="b.stl")
    assert np.allclose(lm.surface.extents, box.extents * 0.1)
    lm = load_mesh(data, PlanParams(up_axis="y"), filename="b.stl")
    # y-up: the file's y (4 m) becomes z, its z (6 m) becomes -y
    assert np.allclose(lm.surface.extents, [2.0, 6.0, 4.0])
    assert np.isclose(lm.surface.bounds[1][1], 0.0) and np.isclose(lm.surface.bounds[0][1], -6.0)


def _binary_stl(tris: np.ndarray, claimed: int | None = None) -> bytes:
    head = b"\0" * 80 + struct.pack("<I", len(tris) if claimed is None else claimed)
    body = b"".join(struct.pack("<12fH", *([0, 0, 0] + list(t.ravel())), 0) for t in tris)
    return head + body


BAD = [
    ("empty", b"", "mesh_empty"),
    ("truncated", _binary_stl(np.random.rand(10, 3, 3))[:-70], "mesh_truncated"),
    ("header lies", _binary_stl(np.random.rand(2, 3, 3), claimed=10**9), "mesh_truncated"),
    ("nan", _binary_stl(np.array([[[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]], float)), "mesh_not_finite"),
    ("on a line", _binary_stl(np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0]]], float)), "mesh_degenerate"),
]


@pytest.mark.parametrize("name,data,code", BAD, ids=[b[0] for b in BAD])
def test_bad_meshes_fail_with_a_code(name, data, code):
    with pytest.raises(MeshError) as err:
        load_mesh(data, filename="m.stl")
    assert err.value.code == code
    assert err.value.message


def test_obj_with_missing_vertices_and_wrong_extension():
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"
    with pytest.raises(MeshError):
        load_mesh(obj, filename="m.obj")
    ply = tower().export(file_type="ply")
    with pytest.raises(MeshError) as err:
        load_mesh(ply, filename="tower.stl")
    assert err.value.code == "mesh_format_mismatch"


def test_too_many_triangles():
    data = tower().export(file_type="stl")
    with pytest.raises(MeshError) as err:
        load_mesh(data, PlanParams(max_triangles=100), filename="t.stl")
    assert err.value.code == "mesh_too_large"


def test_open_multi_part_soup_still_loads_with_a_warning(meshes_dir):
    lm = load_mesh(meshes_dir / "osrf_water_tower.stl")
    assert not lm.watertight and lm.bodies > 1
    assert any("not watertight" in w for w in lm.warnings)


def test_gltf_with_its_buffer_files_beside_it(box, tmp_path):
    """trimesh's own .gltf export writes the geometry into .bin files beside the JSON: read from disk
    it loads; sent as bytes alone (an upload), or with a buffer file missing, the error names them."""
    files = box.export(file_type="gltf")          # {"model.gltf": json, "gltf_buffer_0.bin": ..., ...}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    lm = load_mesh(tmp_path / "model.gltf")
    assert lm.triangles == 12 and np.allclose(lm.surface.bounds, box.bounds, atol=1e-5)
    with pytest.raises(MeshError) as err:
        load_mesh(files["model.gltf"], filename="model.gltf")
    assert err.value.code == "mesh_external_files" and "send a .glb" in err.value.message
    buffers = sorted(n for n in files if n.endswith(".bin"))
    (tmp_path / buffers[0]).unlink()
    with pytest.raises(MeshError) as err:
        load_mesh(tmp_path / "model.gltf")
    assert err.value.code == "mesh_external_files" and buffers[0] in err.value.message


def test_gltf_with_embedded_buffers_loads_from_bytes(box):
    data = trimesh.exchange.gltf.export_gltf(trimesh.Scene(box), embed_buffers=True)["model.gltf"]
    lm = load_mesh(data, filename="model.gltf")
    assert lm.triangles == 12
