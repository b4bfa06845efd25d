"""Synthetic structures for tests, benchmarks and the bundled sample (metres, z up, ground at z=0).

Parts are joined with a boolean union (manifold3d, a dev dependency) so the results are watertight;
`union=False` leaves them as overlapping closed bodies, like many real models.
"""

from __future__ import annotations

import numpy as np
import trimesh


def _union(parts: list[trimesh.Trimesh], union: bool, max_edge: float = 2.0) -> trimesh.Trimesh:
    """Join the parts and split facets to at most `max_edge` metres, like a remeshed inspection
    model (the paper's preprocessing): a 40 m facet can never lie whole inside one camera cone."""
    out = trimesh.boolean.union(parts, engine="manifold") if union else trimesh.util.concatenate(parts)
    v, f = trimesh.remesh.subdivide_to_size(out.vertices, out.faces, max_edge=max_edge, max_iter=20)
    out = trimesh.Trimesh(v, f)
    out.merge_vertices()
    return out


def _cyl(radius: float, p0, p1, sections: int = 32) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], dtype=float), sections=sections)


def tower(height: float = 40.0, radius: float = 3.0, sections: int = 48) -> trimesh.Trimesh:
    """A plain cylinder standing on z=0."""
    return _union([_cyl(radius, [0, 0, 0], [0, 0, height], sections)], union=False)


def tower_two_arms(height: float = 40.0, radius: float = 2.5, arm_length: float = 14.0,
                   arm_radius: float = 1.5, arm_z: float = 26.0, union: bool = True) -> trimesh.Trimesh:
    """A T-like tower: a shaft with two horizontal arms (a branching skeleton). The bundled sample."""
    parts = [
        _cyl(radius, [0, 0, 0], [0, 0, height]),
        _cyl(arm_radius, [0, 0, arm_z], [arm_length, 0, arm_z]),
        _cyl(arm_radius, [0, 0, arm_z], [-arm_length, 0, arm_z]),
    ]
    return _union(parts, union)


def y_shape(height: float = 30.0, radius: float = 2.5, arm: float = 16.0, union: bool = True) -> trimesh.Trimesh:
    """A trunk that forks into two arms rising at 45 degrees."""
    top = np.array([0, 0, height])
    d = arm / np.sqrt(2)
    parts = [
        _cyl(radius, [0, 0, 0], top),
        _cyl(radius * 0.8, top, top + [d, 0, d]),
        _cyl(radius * 0.8, top, top + [-d, 0, d]),
        trimesh.creation.icosphere(subdivisions=2, radius=radius).apply_translation(top),
    ]
    return _union(parts, union)


def wind_turbine(hub_height: float = 80.0, blade_length: float = 40.0, union: bool = True) -> trimesh.Trimesh:
    """Tapered tower, nacelle and three long thin blades in the x-z plane (rotor facing -y)."""
    tower_mesh = _cyl(3.0, [0, 0, 0], [0, 0, hub_height], sections=40)
    v = tower_mesh.vertices.copy()
    v[:, :2] *= (1.0 - 0.45 * v[:, 2:3] / hub_height)  # taper to 55% at the top
    tower_mesh = trimesh.Trimesh(v, tower_mesh.faces)
    nacelle = trimesh.creation.box(extents=[4.0, 12.0, 4.0]).apply_translation([0, 2.0, hub_height + 1.0])
    hub_c = np.array([0.0, -4.5, hub_height + 1.0])
    hub = trimesh.creation.icosphere(subdivisions=2, radius=2.0).apply_translation(hub_c)
    parts = [tower_mesh, nacelle, hub]
    for k in range(3):
        a = np.radians(90 + 120 * k)
        axis = np.array([np.cos(a), 0.0, np.sin(a)])
        blade = trimesh.creation.box(extents=[blade_length, 0.6, 2.4])
        # blade long axis along local x, then rotate into the rotor plane (x-z) at angle a
        rot = trimesh.transformations.rotation_matrix(-a, [0, 1, 0])
        blade.apply_transform(rot)
        blade.apply_translation(hub_c + axis * (blade_length / 2 + 1.0))
        parts.append(blade)
    return _union(parts, union)


def box_building(width: float = 20.0, depth: float = 12.0, height: float = 30.0) -> trimesh.Trimesh:
    """A box standing on z=0, subdivided so facets are a few metres across."""
    box = trimesh.creation.box(extents=[width, depth, height]).apply_translation([0, 0, height / 2])
    return _union([box], union=False)
