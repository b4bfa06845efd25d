"""Stage 3, spiral-guided viewpoints: the paper's equations (1)-(10) along every skeleton curve.

Per curve: resample at d_curve (1-4), central-difference tangents smoothed over w = 1 (5-6), a basis
(u, v) perpendicular to the tangent carried by parallel transport so theta means the same direction
from one sample to the next (8), theta_k = theta_start + k d_angle (7), a ray from q_k along r_k to the
structure's outer surface (the primary curve one side, branch curves both sides: the double spiral),
viewpoint = hit + r_k d_view (9), looking along -r_k (10).

Beyond the paper: where a single-spiral curve runs through a hollow (the axis of an open tube such as
a cooling tower or a chimney), the same rays also give an inner spiral: the first surface the ray
meets (the inner wall), viewed from d_view back along the ray, looking along +r_k (side INNER).
"""

from __future__ import annotations

import numpy as np

from .raycast import RayCaster
from .types import Occupancy, Skeleton, Viewpoints

# Viewpoints.side of an inner-spiral viewpoint (outer spirals are +1 and -1, gap fill 0)
INNER = 2


def resample(curve: np.ndarray, step: float, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc length s_k = (k + offset) d_curve, k = 0..m-1 (eqs. 1-4); returns (points, k + offset)."""
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    m = int(np.floor(total / step)) + 1
    k = np.arange(m) + offset
    s = k * step
    k, s = k[s <= total + 1e-9], s[s <= total + 1e-9]
    pts = np.column_stack([np.interp(s, cum, curve[:, d]) for d in range(3)])
    return pts, k


def tangents(q: np.ndarray) -> np.ndarray:
    """Central differences (forward/backward at the ends, eq. 5), moving average over w = 1 (eq. 6)."""
    if len(q) == 1:
        return np.array([[0.0, 0.0, 1.0]])
    d = np.empty_like(q)
    d[1:-1] = q[2:] - q[:-2]
    d[0] = q[1] - q[0]
    d[-1] = q[-1] - q[-2]
    padded = np.vstack([d[:1], d, d[-1:]])
    sm = (padded[:-2] + padded[1:-1] + padded[2:]) / 3.0
    n = np.linalg.norm(sm, axis=1, keepdims=True)
    return sm / np.maximum(n, 1e-12)


def transported_basis(t: np.ndarray, reference: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """u_k, v_k perpendicular to t_k; u_0 from a fixed world axis, then parallel transport."""
    u = np.empty_like(t)
    ref = np.array([1.0, 0.0, 0.0]) if reference is None else reference
    if abs(np.dot(ref, t[0])) > 0.9:
        ref = np.array([0.0, 1.0, 0.0])
    u0 = ref - np.dot(ref, t[0]) * t[0]
    u[0] = u0 / np.linalg.norm(u0)
    for k in range(1, len(t)):
        w = u[k - 1] - np.dot(u[k - 1], t[k]) * t[k]
        n = np.linalg.norm(w)
        if n < 1e-9:  # tangent flipped: keep any perpendicular
            w = np.cross(t[k], [0.0, 0.0, 1.0]) if abs(t[k][2]) < 0.9 else np.cross(t[k], [1.0, 0.0, 0.0])
            n = np.linalg.norm(w)
        u[k] = w / n
    v = np.cross(t, u)
    return u, v


def outer_hits(caster: RayCaster, solid_occ: Occupancy, origins: np.ndarray, dirs: np.ndarray,
               max_steps: int = 16) -> np.ndarray:
    """Distance to the outermost surface crossing: the first hit beyond which the ray is outside the
    structure (skipping inner faces of overlapping or hollow parts), or the last hit when the ray
    then escapes. inf where the ray never hits."""
    n = len(origins)
    t_out = np.full(n, np.inf)
    last = np.full(n, np.inf)
    travelled = np.zeros(n)
    alive = np.arange(n)
    eps = 1e-6 * caster.extent
    # past the shell voxels (the surface's own, dilated by the closing) at 1.5 and 2.5 voxels
    probes = (1.5 * solid_occ.voxel, 2.5 * solid_occ.voxel)
    for _ in range(max_steps):
        if len(alive) == 0:
            break
        t = caster.first_hit(origins[alive] + dirs[alive] * travelled[alive, None], dirs[alive])
        hit = np.isfinite(t)
        escaped = alive[~hit]
        t_out[escaped] = last[escaped]
        alive = alive[hit]
        travelled[alive] += t[hit]
        last[alive] = travelled[alive]
        out = np.zeros(len(alive), bool)
        for pr in probes:
            out |= ~solid_occ.occupied(origins[alive] + dirs[alive] * (travelled[alive, None] + pr))
        t_out[alive[out]] = travelled[alive[out]]
        alive = alive[~out]
        travelled[alive] += eps
    return t_out


def spiral_viewpoints(skeleton: Skeleton, caster: RayCaster, solid_occ: Occupancy, view_distance: float,
                      curve_step: float, angle_step_deg: float, start_angle_deg: float,
                      curves: list[int] | None = None, start_offsets_deg: dict[int, float] | None = None,
                      sample_offset: float = 0.0) -> Viewpoints:
    """Candidate viewpoints of the given curves (all by default), in spiral order per curve.

    `sample_offset` 0.5 gives the densified samples half way between the regular ones (same spiral).
    `start_offsets_deg[c]` rotates curve c's theta_start (the paper's 10-degree retry on a bad connection).
    """
    parts = []
    start_offsets_deg = start_offsets_deg or {}
    for c in (range(len(skeleton.curves)) if curves is None else curves):
        curve = skeleton.curves[c]
        q, k = resample(curve, curve_step, sample_offset)
        if len(q) == 0:
            continue
        # tangents from the regular samples so densified ones share the same frame
        t = tangents(q) if len(q) > 1 else tangents(curve[[0, -1]])[:1]
        u, v = transported_basis(t)
        theta = np.radians(start_angle_deg + start_offsets_deg.get(c, 0.0) + k * angle_step_deg)
        r = np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v
        single = c == skeleton.primary or _is_root_curve(skeleton, c)
        for side in ([1] if single else [1, -1]):
            rs = r * side
            th = outer_hits(caster, solid_occ, q, rs)
            ok = np.isfinite(th)
            hit = q[ok] + rs[ok] * th[ok, None]
            pos = hit + rs[ok] * view_distance
            parts.append(Viewpoints(position=pos, direction=-rs[ok], target=hit,
                                    curve=np.full(ok.sum(), c), sample=k[ok].astype(float),
                                    side=np.full(ok.sum(), side)))
            if single:
                parts.append(_inner_spiral(caster, solid_occ, q, rs, k, th, view_distance, c))
    return Viewpoints.concat(parts)


def _inner_spiral(caster: RayCaster, solid_occ: Occupancy, q, r, k, t_outer, view_distance: float, c: int) -> Viewpoints:
    """Where the curve point lies in free space (a hollow) and its ray meets a surface (at or before the
    outer crossing): that first surface seen from d_view back along the ray (the camera toward the
    hollow's axis)."""
    free = ~solid_occ.occupied(q)
    if not free.any():
        return Viewpoints.empty()
    t1 = np.full(len(q), np.inf)
    t1[free] = caster.first_hit(q[free], r[free])
    # a real inner wall: beyond a couple of voxels (not a surface grazing the curve); a wall thinner
    # than outer_hits' probes is both the inner and the outer crossing, and its inner face is wanted too
    ok = free & np.isfinite(t1) & (t1 > 2.0 * solid_occ.voxel) & (t1 <= t_outer)
    hit = q[ok] + r[ok] * t1[ok, None]
    return Viewpoints(position=hit - r[ok] * view_distance, direction=r[ok], target=hit,
                      curve=np.full(ok.sum(), c), sample=k[ok].astype(float), side=np.full(ok.sum(), INNER))


def _is_root_curve(skeleton: Skeleton, c: int) -> bool:
    """A curve leaving the root (free lowest end) of its own tree: flown as a single spiral."""
    start = skeleton.curve_nodes[c][0]
    deg = skeleton.node_degree()
    return deg[start] == 1 and not np.any(skeleton.curve_nodes[:, 1] == start)
