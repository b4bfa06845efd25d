"""A real camera (a pinhole with a rectangular sensor) and the coverage contract of camera-grade plans.

A photo from viewpoint p with unit direction d covers a facet when
- its three corners lie inside the image's rectangular frame: the frame is level, its horizontal axis
  d x up normalised (+x for a straight-down or straight-up view), its vertical axis that axis x d;
- the corners are within `max_range` of p and the segments from p to them unoccluded (the ray caster
  of visibility.py decides that, exactly as for the paper's cone);
- at the facet's centroid c the ground sampling distance |p - c| x 1000 x pixel pitch / focal length
  (mm/px) is at most `gsd_mm`, and the angle between the facet's normal (either side) and p - c is at
  most `max_incidence_deg` (a facet of zero area has no normal and never qualifies).
Photos of one facet count as separate views only when their lines of sight to its centroid differ by
at least MIN_SEPARATION_DEG (photogrammetry triangulates: the same pose twice is one view).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import sparse

from .visibility import CULL_RATIO, VisibilityModel

UP = np.array([0.0, 0.0, 1.0])
MIN_SEPARATION_DEG = 5.0
# |d x up| below this is a straight-down (or straight-up) view: the frame's horizontal axis is +x
_VERTICAL_SINE = 1e-9
_BLOCK = 32   # vertices per block of the Morton order that the frame and range test passes over at once


class Camera(BaseModel):
    """Sensor size (mm), lens focal length (mm) and image size (px) of a photo camera."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    sensor_width_mm: float = Field(..., gt=0, le=100, description="Sensor width, millimetres (the image's long side).")
    sensor_height_mm: float = Field(..., gt=0, le=100, description="Sensor height, millimetres.")
    focal_length_mm: float = Field(..., gt=0, le=1000, description="Real (not 35 mm equivalent) focal length, millimetres.")
    image_width_px: int = Field(..., ge=16, le=100_000, description="Image width, pixels.")
    image_height_px: int = Field(..., ge=16, le=100_000, description="Image height, pixels.")

    @property
    def pixel_pitch_mm(self) -> float:
        return self.sensor_width_mm / self.image_width_px

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.sensor_width_mm / (2.0 * self.focal_length_mm)))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.sensor_height_mm / (2.0 * self.focal_length_mm)))

    @property
    def half_tangents(self) -> tuple[float, float]:
        """tan of half the horizontal and half the vertical field of view."""
        return self.sensor_width_mm / (2.0 * self.focal_length_mm), self.sensor_height_mm / (2.0 * self.focal_length_mm)

    def footprint_m(self, distance_m: float) -> tuple[float, float]:
        """Width and height, metres, of the image on a plane facing the camera at `distance_m`."""
        return (distance_m * self.sensor_width_mm / self.focal_length_mm,
                distance_m * self.sensor_height_mm / self.focal_length_mm)

    def gsd_mm(self, distance_m):
        """Ground sampling distance, mm/px, at `distance_m` along the line of sight."""
        return np.asarray(distance_m) * 1000.0 * self.pixel_pitch_mm / self.focal_length_mm

    def distance_for_gsd(self, gsd_mm: float) -> float:
        """The farthest distance, metres, at which the GSD is `gsd_mm` (QGroundControl's CameraCalc)."""
        return gsd_mm / 1000.0 * self.focal_length_mm / self.pixel_pitch_mm

    def frame_corner_factor(self) -> float:
        """|p - corner| / |p - centre| for the image's corner on a plane facing the camera."""
        th, tv = self.half_tangents
        return math.sqrt(1.0 + th * th + tv * tv)


# Presets: the wide (survey) cameras inspection crews fly. Each figure's source is given; the real focal
# length, not the 35 mm equivalent, is what the GSD needs.
PRESETS: dict[str, Camera] = {
    # DJI Mavic 3 Enterprise (M3E), wide camera: 4/3" CMOS 17.3 x 13.0 mm, 20 MP 5280 x 3956, 24 mm equivalent,
    # real focal 12.29 mm (the EXIF focal length). Confirmed in public planner code that quotes the maker's
    # figures (e.g. EnviAeroSurvey's platform database: m3e_wide sw 17.3, sh 13.0, iw 5280, ih 3956, f 12.29;
    # several WPML planners' M3E_WIDE payload entries give the same).
    "mavic3e_wide": Camera(sensor_width_mm=17.3, sensor_height_mm=13.0, focal_length_mm=12.29,
                           image_width_px=5280, image_height_px=3956),
    # DJI Matrice 30 (M30), wide camera: 1/2" CMOS 12 MP, 24 mm equivalent, DFOV 84 degrees (DJI's M30 page,
    # as copied by resellers); photo 4000 x 3000 and a 6.4 mm x 4.8 mm sensor with a 4.5 mm lens as public GSD
    # code uses them (4.5 mm on a 8.0 mm diagonal gives a DFOV of 83.3 degrees, consistent with 84). Not read
    # on DJI's own specification sheet here: check against a photo's EXIF before relying on it.
    "m30_wide": Camera(sensor_width_mm=6.4, sensor_height_mm=4.8, focal_length_mm=4.5,
                       image_width_px=4000, image_height_px=3000),
    # DJI Zenmuse P1 with the DL 35 mm F2.8 LS ASPH lens: full frame 35.9 x 24 mm, 45 MP 8192 x 5460
    # (public planner code: EnviAeroSurvey p1_35, drone-planner tables; a published P1 35 mm calibration of
    # fx = 8201 px, i.e. 35.94 mm on a 4.38 um pitch, agrees).
    "p1_35mm": Camera(sensor_width_mm=35.9, sensor_height_mm=24.0, focal_length_mm=35.0,
                      image_width_px=8192, image_height_px=5460),
    # DJI Zenmuse H20, wide camera: 1/2.3" CMOS 12 MP, 4.5 mm lens (public GSD code: sensor width 6.17 mm,
    # focal 4.5 mm). The image size 4056 x 3040 and the 4.55 mm sensor height (the usual 1/2.3" format) are
    # NOT confirmed at a source here; DJI's figure of DFOV 82.9 degrees would mean a 4.3 mm focal on this
    # sensor, so the GSD could be about 4 % finer than this preset says.
    "h20_wide": Camera(sensor_width_mm=6.17, sensor_height_mm=4.55, focal_length_mm=4.5,
                       image_width_px=4056, image_height_px=3040),
}


def resolve_camera(camera) -> Camera | None:
    """A Camera from a preset name, a Camera or a dict of its fields (None stays None)."""
    if camera is None or isinstance(camera, Camera):
        return camera
    if isinstance(camera, str):
        return PRESETS[camera]
    return Camera(**camera)


# --- the contract, vectorised ------------------------------------------------------------------

def frame_axes(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The level image frame of unit view directions (k, 3): horizontal axis d x up normalised (+x for a
    straight-down or straight-up view) and vertical axis horizontal x d."""
    d = np.atleast_2d(np.asarray(directions, dtype=np.float64))
    right = np.cross(d, UP)
    norm = np.linalg.norm(right, axis=1, keepdims=True)
    vertical_view = norm[:, 0] < _VERTICAL_SINE
    right = np.where(vertical_view[:, None], np.array([1.0, 0.0, 0.0]), right / np.maximum(norm, 1e-300))
    return right, np.cross(right, d)


def in_frame(rel: np.ndarray, direction: np.ndarray, right: np.ndarray, vertical: np.ndarray,
             camera: Camera) -> np.ndarray:
    """Which points, given relative to the camera (`rel` = point - p, shape (..., 3)), lie inside the
    rectangular frame of one view (direction, right, vertical: (3,) each, or broadcastable to rel)."""
    return within_frame(np.einsum("...j,...j->...", rel, direction), np.einsum("...j,...j->...", rel, right),
                        np.einsum("...j,...j->...", rel, vertical), camera)


def within_frame(z: np.ndarray, x: np.ndarray, y: np.ndarray, camera: Camera) -> np.ndarray:
    """The frame test on points given in the view's axes: z along the direction, x and y along its
    horizontal and vertical axes."""
    th, tv = camera.half_tangents
    return (z > 0.0) & (np.abs(x) <= th * z) & (np.abs(y) <= tv * z)


def pitch_deg(directions: np.ndarray) -> np.ndarray:
    """Gimbal pitch of unit view directions, degrees: 0 level, -90 straight down, +90 straight up."""
    return np.degrees(np.arcsin(np.clip(np.atleast_2d(directions)[:, 2], -1.0, 1.0)))


def facet_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and unit normals of the facets (a zero normal for a facet of zero area)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return tri.mean(axis=1), np.where(length > 0, n / np.maximum(length, 1e-300), 0.0)


def quality_ok(position: np.ndarray, centroids: np.ndarray, normals: np.ndarray, camera: Camera,
               gsd_mm: float | None, max_incidence_deg: float | None) -> np.ndarray:
    """The centroid tests of the contract for facets seen from `position` (3,) (or positions (k, 3)
    paired with the facets): GSD at most gsd_mm, incidence at most max_incidence_deg (None: no limit)."""
    los = np.asarray(position, dtype=np.float64) - centroids
    shape = los.shape[:-1]
    los = los.reshape(-1, 3)   # einsum's row dots: this runs once per view on thousands of facets
    dist = np.sqrt(np.einsum("ij,ij->i", los, los))
    ok = dist > 0
    if gsd_mm is not None:
        ok &= camera.gsd_mm(dist) <= gsd_mm
    if max_incidence_deg is not None:
        normals = np.broadcast_to(normals, shape + (3,)).reshape(-1, 3)
        cos_inc = np.abs(np.einsum("ij,ij->i", los, normals)) / np.maximum(dist, 1e-300)
        ok &= cos_inc >= math.cos(math.radians(max_incidence_deg)) - 1e-12
    return ok.reshape(shape)


def incidence_deg(position, centroids: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The angle, degrees, between each facet's normal (either side) and the line to the camera."""
    los = np.asarray(position, dtype=np.float64) - centroids
    cos_inc = np.abs(np.sum(los * normals, axis=-1)) / np.maximum(np.linalg.norm(los, axis=-1), 1e-300)
    return np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))


# --- the multi-view count ------------------------------------------------------------------------

def distinct_views(facets: np.ndarray, lines: np.ndarray, n_facets: int, cap: int,
                   min_separation_deg: float = MIN_SEPARATION_DEG) -> np.ndarray:
    """Per facet, the largest number of its photos whose lines of sight (unit vectors `lines`, one per
    (photo, facet) pair listed in `facets`) pairwise differ by at least min_separation_deg, capped at `cap`.

    Exact, not greedy: the definition counts photos as separate views when their lines differ by the
    separation, and a greedy pick in photo order undercounts where a photo between two others is within
    the separation of both (one view found where two are there). A greedy pass, vectorised over the
    facets, settles most of them (a count that reaches `cap`, or one equal to the number of photos, is
    exact); the rest are searched exhaustively (the largest set of pairwise separated lines)."""
    facets = np.asarray(facets, dtype=np.int64)
    lines = np.asarray(lines, dtype=np.float64)
    counts = np.zeros(n_facets, np.int64)
    if len(facets) == 0 or cap <= 0:
        return counts
    cos_sep = math.cos(math.radians(min_separation_deg))
    order = np.argsort(facets, kind="stable")
    f_sorted, u_sorted = facets[order], lines[order]
    start = np.searchsorted(f_sorted, np.arange(n_facets))
    n_photos = np.bincount(f_sorted, minlength=n_facets)
    counts, _ = _greedy_views(f_sorted, u_sorted, start, n_facets, cap, cos_sep)
    unsettled = np.nonzero((counts < cap) & (counts < n_photos))[0]
    for f in unsettled:
        u = u_sorted[start[f]:start[f] + n_photos[f]]
        counts[f] = _largest_separated(u, cos_sep, cap, int(counts[f]))
    return counts


def _greedy_views(f_sorted: np.ndarray, u_sorted: np.ndarray, start: np.ndarray, n_facets: int, cap: int,
                  cos_sep: float) -> tuple[np.ndarray, np.ndarray]:
    """The greedy pass over (photo, facet) pairs sorted by facet: per facet the pairs taken in order when
    apart from all taken before, up to `cap`. Returns the counts and the taken pairs' indices (-1 pads)."""
    counts = np.zeros(n_facets, np.int64)
    taken = np.full((n_facets, cap), -1, np.int64)
    if len(f_sorted) == 0:
        return counts, taken
    rank = np.arange(len(f_sorted)) - start[f_sorted]
    by_rank = np.argsort(rank, kind="stable")   # the pairs of each rank, in order, by one sort
    cut = np.searchsorted(rank[by_rank], np.arange(int(rank.max()) + 2))
    kept = np.zeros((n_facets, cap, 3))
    for r in range(len(cut) - 1):
        at = by_rank[cut[r]:cut[r + 1]]
        f = f_sorted[at]
        room = counts[f] < cap
        at, f = at[room], f[room]
        if len(at) == 0:
            continue
        dots = np.einsum("kcj,kj->kc", kept[f], u_sorted[at])
        used = np.arange(cap)[None, :] < counts[f][:, None]
        apart = ~np.any(used & (dots > cos_sep), axis=1)
        at, f = at[apart], f[apart]
        kept[f, counts[f]] = u_sorted[at]
        taken[f, counts[f]] = at
        counts[f] += 1
    return counts, taken


def _largest_separated(u: np.ndarray, cos_sep: float, cap: int, found: int) -> int:
    """The size of the largest set of rows of `u` pairwise separated (dot at most cos_sep), capped at
    `cap`, knowing a set of `found` exists: the sets of one more are tried until none exists."""
    apart = (u @ u.T) <= cos_sep
    best = found
    for size in range(found + 1, min(cap, len(u)) + 1):
        if not _has_separated_set(apart, size):
            break
        best = size
    return best


def _has_separated_set(apart: np.ndarray, size: int) -> bool:
    """Whether `size` rows are pairwise apart (a clique of that size in the graph `apart`)."""
    if size <= 1:
        return len(apart) >= size
    if size == 2:
        return bool(np.any(np.triu(apart, 1)))
    if size == 3:
        a = apart.astype(np.int64)
        np.fill_diagonal(a, 0)
        return bool(np.any((a @ a) * a > 0))

    def extend(candidates: np.ndarray, need: int) -> bool:
        if need == 0:
            return True
        if len(candidates) < need:
            return False
        for i, v in enumerate(candidates):
            if extend(candidates[i + 1:][apart[v, candidates[i + 1:]]], need - 1):
                return True
        return False

    return extend(np.arange(len(apart)), size)


def lines_of_sight(positions: np.ndarray, seen: list[np.ndarray], centroids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(facet index, unit line of sight from the centroid to the photo) for every (photo, facet) pair."""
    counts = np.array([len(s) for s in seen], dtype=np.int64)
    if counts.sum() == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    facets = np.concatenate(seen).astype(np.int64)
    los = np.repeat(np.asarray(positions, dtype=np.float64), counts, axis=0) - np.take(centroids, facets, axis=0)
    return facets, los / np.maximum(np.sqrt(np.einsum("ij,ij->i", los, los))[:, None], 1e-300)


def views_per_facet(positions: np.ndarray, seen: list[np.ndarray], centroids: np.ndarray, cap: int) -> np.ndarray:
    """The distinct views (distinct_views) of every facet from photos at `positions` seeing `seen`."""
    facets, lines = lines_of_sight(positions, seen, centroids)
    return distinct_views(facets, lines, len(centroids), cap)


# --- the camera's visibility: the paper's vertex rays, the camera's frame and the centroid tests ----------

class CameraVisibility(VisibilityModel):
    """VisibilityModel with the camera's rectangular frame instead of the cone, and the GSD and incidence
    tests at each facet's centroid after the corner rays (the ray casting, the Morton order, the
    back-facing cull and the sparse facet count are VisibilityModel's)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, caster, camera: Camera, max_range: float,
                 gsd_mm: float | None, max_incidence_deg: float | None, outward_normals: np.ndarray | None = None):
        # the cone's aperture is the frame's diagonal: sight_search's cheap pre-test stays a superset
        th, tv = camera.half_tangents
        super().__init__(vertices, faces, caster, 2.0 * math.degrees(math.atan(math.hypot(th, tv))), max_range,
                         outward_normals)
        self.camera = camera
        self.gsd_limit_mm = gsd_mm
        self.max_incidence_deg = max_incidence_deg
        self.centroids, self.facet_normals = facet_geometry(self.vertices, self.faces)
        # gap filling's candidates are posed within the gimbal's pitch range (degrees)
        self.pitch_limits_deg = (-90.0, 90.0)
        self._blocks: tuple[np.ndarray, np.ndarray] | None = None

    def corners_in_view(self, tri: np.ndarray, positions: np.ndarray, aims: np.ndarray) -> np.ndarray:
        """The frame and range for the three corners, the centroid tests, and the aim's pitch within the
        gimbal's range."""
        right, vertical = frame_axes(aims)
        rel = tri - positions[:, None]
        inside = in_frame(rel, aims[:, None], right[:, None], vertical[:, None], self.camera)
        inside &= np.linalg.norm(rel, axis=2) <= self.max_range
        centre = tri.mean(axis=1)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        ok = np.all(inside, axis=1) & quality_ok(positions, centre, normal, self.camera, self.gsd_limit_mm,
                                                 self.max_incidence_deg)
        pitch = pitch_deg(aims)
        return ok & (pitch >= self.pitch_limits_deg[0] - 1e-9) & (pitch <= self.pitch_limits_deg[1] + 1e-9)

    def _in_cone(self, ids: np.ndarray, pts: np.ndarray, position: np.ndarray, direction: np.ndarray,
                 axes: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        right, vertical = axes if axes is not None else (a[0] for a in frame_axes(direction))
        rel = pts - position
        dist2 = np.einsum("ij,ij->i", rel, rel)
        # the three axes in one product: this runs once per view on every vertex near the frame
        inside = within_frame(*(rel @ np.stack([direction, right, vertical], axis=1)).T, self.camera)
        ids = ids[inside & (dist2 <= self.max_range * self.max_range) & (dist2 > 0)]
        if self.normals is not None and len(ids) * CULL_RATIO > len(self.faces):
            ids = self._facing(ids, position)
        return ids

    def qualified(self, position: np.ndarray, facets: np.ndarray) -> np.ndarray:
        """Those of `facets` (seen by corner rays from `position`) that pass the centroid tests."""
        # np.take: a row gather cheaper than fancy indexing (this runs once per view)
        ok = quality_ok(position, np.take(self.centroids, facets, axis=0), np.take(self.facet_normals, facets, axis=0),
                        self.camera, self.gsd_limit_mm, self.max_incidence_deg)
        return facets[ok]

    # VisibilityModel.visible_facets by the camera's contract, in an order that spares work: the blocks of
    # vertices (runs of the Morton order) wholly outside a view's frame or range are passed over, and of
    # the vertices in the frame only the corners of facets that have all three there and pass the
    # centroid tests are cast (the other facets are not covered whatever the rays say)
    def _views_filter(self, ids: np.ndarray, pts: np.ndarray, positions: np.ndarray, directions: np.ndarray,
                      all_vertices: bool):
        if not all_vertices:
            return super()._views_filter(ids, pts, positions, directions, all_vertices)
        near = self._blocks_in_view(positions, directions)
        right, vertical = frame_axes(directions)   # once for all views, not per view

        def in_view(i):
            m = np.repeat(near[i], _BLOCK)[:len(ids)]
            return self._in_cone(ids[m], pts[m], positions[i], directions[i], (right[i], vertical[i]))

        return in_view

    def _batch_facets(self, positions: np.ndarray, cands: list[np.ndarray], keep: np.ndarray | None) -> list[np.ndarray]:
        return self._covered_facets(positions, cands, keep)

    def _block_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre and radius of the bounding sphere of each run of _BLOCK vertices in the Morton order."""
        if self._blocks is None:
            n = len(self.order)
            pad = (-n) % _BLOCK
            idx = np.concatenate([self.order, np.repeat(self.order[-1:], pad)]).reshape(-1, _BLOCK)
            pts = self.vertices[idx]
            centre = (pts.min(axis=1) + pts.max(axis=1)) / 2.0
            radius = np.sqrt(np.max(np.sum((pts - centre[:, None]) ** 2, axis=2), axis=1))
            self._blocks = (centre, radius + 1e-6 * self.caster.extent)   # (a margin for rounding)
        return self._blocks

    def _blocks_in_view(self, positions: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(views, blocks) bool: whether a block's sphere reaches into the view's frame and range. The
        frame's side tests |x| - tan(half angle) z are sqrt(1 + tan^2)-Lipschitz, so a sphere whose
        centre fails one by more than that times its radius holds no vertex inside the frame."""
        if len(self.order) == 0:
            return np.zeros((len(positions), 0), bool)
        centre, radius = self._block_bounds()
        th, tv = self.camera.half_tangents
        right, vertical = frame_axes(directions)
        out = np.empty((len(positions), len(centre)), bool)
        for s in range(0, len(positions), 64):
            sl = slice(s, s + 64)
            rel = centre[None] - positions[sl, None]
            z = np.einsum("kbj,kj->kb", rel, directions[sl])
            x = np.abs(np.einsum("kbj,kj->kb", rel, right[sl]))
            y = np.abs(np.einsum("kbj,kj->kb", rel, vertical[sl]))
            out[sl] = ((x - th * z <= radius * math.sqrt(1.0 + th * th))
                       & (y - tv * z <= radius * math.sqrt(1.0 + tv * tv))
                       & (np.sqrt(np.einsum("kbj,kbj->kb", rel, rel)) - radius <= self.max_range))
        return out

    def _covered_facets(self, positions: np.ndarray, cands: list[np.ndarray], keep: np.ndarray | None) -> list[np.ndarray]:
        """Per view of a batch, the facets covered: those whose three corners are among its in-frame
        vertices `cands` (of `keep`, when given) and that pass the centroid tests, with the rays to
        their corners unoccluded (only those corners are cast)."""
        indptr = np.concatenate([[0], np.cumsum([len(c) for c in cands])])
        in_frame_v = sparse.csr_matrix((np.ones(indptr[-1], np.int8), np.concatenate(cands), indptr),
                                       shape=(len(cands), len(self.vertices)))
        corners = (in_frame_v @ self.incidence_t).tocsr()    # corners in the frame, per view and facet
        rows = np.repeat(np.arange(len(cands)), np.diff(corners.indptr))
        whole = corners.data == 3
        rows, facets = rows[whole], corners.indices[whole].astype(np.int64)
        if keep is not None:
            rows, facets = rows[keep[facets]], facets[keep[facets]]
        cut = np.searchsorted(rows, np.arange(len(cands) + 1))
        need = np.zeros(len(self.vertices), bool)
        passed, targets = [], []
        for r, c in enumerate(cands):
            f = self.qualified(positions[r], facets[cut[r]:cut[r + 1]])
            need[np.take(self.faces, f, axis=0)] = True
            passed.append(f)
            targets.append(c[need[c]])     # in the Morton order of c
            need[c] = False
        n_rays = np.array([len(t) for t in targets], dtype=np.int64)
        flat = np.concatenate(targets) if n_rays.sum() else np.zeros(0, np.int64)
        self.rays_cast += len(flat)
        occ = self.caster.occluded(np.repeat(positions, n_rays, axis=0), self.vertices[flat], self.end_margin)
        ray_cut = np.concatenate([[0], np.cumsum(n_rays)])
        seen = np.zeros(len(self.vertices), bool)
        out = []
        for r, f in enumerate(passed):
            hit = flat[ray_cut[r]:ray_cut[r + 1]]
            seen[hit] = ~occ[ray_cut[r]:ray_cut[r + 1]]
            tri = np.take(self.faces, f, axis=0)
            out.append(np.sort(f[seen[tri[:, 0]] & seen[tri[:, 1]] & seen[tri[:, 2]]]))
            seen[hit] = False
        return out

    def best_gsd_mm(self, positions: np.ndarray, seen: list[np.ndarray]) -> np.ndarray:
        """Per facet, the finest GSD (mm/px) of the photos that cover it (inf where none does)."""
        best = np.full(len(self.faces), np.inf)
        facets, _ = lines_of_sight(positions, seen, self.centroids)
        if len(facets):
            counts = np.array([len(s) for s in seen])
            dist = np.linalg.norm(np.repeat(np.atleast_2d(positions), counts, axis=0) - self.centroids[facets], axis=1)
            np.minimum.at(best, facets, self.camera.gsd_mm(dist))
        return best


# --- the views a plan has so far, for gap filling and pruning ---------------------------------------

def flat_ranges(start: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The indices start[k] .. start[k] + lengths[k] - 1 of every k, concatenated in order."""
    return np.repeat(start - np.cumsum(lengths) + lengths, lengths) + np.arange(int(lengths.sum()))


class SightPairs:
    """Every (photo, facet) pair of some photos with its unit line of sight (centroid to photo), sorted by
    facet and, within a facet, by photo: computed once in the first pass and shared by its tally and the
    preselection's setup."""

    def __init__(self, facet: np.ndarray, photo: np.ndarray, line: np.ndarray, n_photos: int):
        self.facet, self.photo, self.line, self.n_photos = facet, photo, line, int(n_photos)

    @staticmethod
    def of(positions: np.ndarray, seen: list[np.ndarray], centroids: np.ndarray) -> "SightPairs":
        """The pairs of photos at `positions` seeing `seen` (photo i is the i-th given)."""
        facets, lines = lines_of_sight(np.asarray(positions, dtype=np.float64).reshape(-1, 3), seen, centroids)
        photo = np.repeat(np.arange(len(seen)), [len(x) for x in seen])
        order = np.argsort(facets, kind="stable")
        return SightPairs(facets[order], photo[order], np.take(lines, order, axis=0), len(seen))

    def spans(self, n_facets: int) -> tuple[np.ndarray, np.ndarray]:
        """Per facet, the first and one past the last of its pairs."""
        facets = np.arange(n_facets)
        return np.searchsorted(self.facet, facets), np.searchsorted(self.facet, facets, side="right")

    def among(self, photos: np.ndarray) -> "SightPairs":
        """The pairs of `photos` (indices of this one's photos), renumbered 0.. in the order given; within
        a facet they stay in this one's photo order (not the order given)."""
        local = np.full(self.n_photos, -1, np.int64)
        local[np.asarray(photos, dtype=np.int64)] = np.arange(len(photos))
        keep = local[self.photo] >= 0
        return SightPairs(self.facet[keep], local[self.photo[keep]], self.line[keep], len(photos))


class ViewTally:
    """Up to `need` lines of sight per facet, pairwise at least MIN_SEPARATION_DEG apart, kept as photos
    are added (a greedy count: never more than the exact one, distinct_views, which the stats use).
    `covered` is the facets with `need` of them; `gain` is what a photo would add toward that."""

    def __init__(self, centroids: np.ndarray, need: int):
        self.centroids = np.asarray(centroids, dtype=np.float64)
        self.need = int(need)
        self.lines = np.zeros((len(self.centroids), self.need, 3))
        self.count = np.zeros(len(self.centroids), np.int64)
        self.cos_sep = math.cos(math.radians(MIN_SEPARATION_DEG))

    @property
    def covered(self) -> np.ndarray:
        return self.count >= self.need

    def _adds(self, position: np.ndarray, facets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        facets = np.asarray(facets, dtype=np.int64)
        u = np.asarray(position, dtype=np.float64) - self.centroids[facets]
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
        dots = np.einsum("kcj,kj->kc", self.lines[facets], u)
        used = np.arange(self.need)[None, :] < self.count[facets][:, None]
        return u, (self.count[facets] < self.need) & ~np.any(used & (dots > self.cos_sep), axis=1)

    def gain(self, position: np.ndarray, facets: np.ndarray) -> int:
        return int(self._adds(position, facets)[1].sum())

    def add(self, position: np.ndarray, facets: np.ndarray) -> None:
        u, adds = self._adds(position, facets)
        f = np.asarray(facets, dtype=np.int64)[adds]
        self.lines[f, self.count[f]] = u[adds]
        self.count[f] += 1

    @staticmethod
    def of(positions: np.ndarray, seen: list[np.ndarray], centroids: np.ndarray, need: int) -> "ViewTally":
        """The tally of the photos added in the order given (their greedy pass, vectorised over the
        facets: the same views as adding them one by one)."""
        return ViewTally.of_pairs(SightPairs.of(positions, seen, centroids), centroids, need)

    @staticmethod
    def of_pairs(pairs: SightPairs, centroids: np.ndarray, need: int) -> "ViewTally":
        """ViewTally.of from the photos' SightPairs (their photo order within a facet is the order added)."""
        tally = ViewTally(centroids, need)
        if len(pairs.facet) == 0 or tally.need <= 0:
            return tally
        f_sorted, u_sorted = pairs.facet, pairs.line
        start, _ = pairs.spans(len(tally.centroids))
        tally.count, taken = _greedy_views(f_sorted, u_sorted, start, len(tally.centroids), tally.need, tally.cos_sep)
        tally.lines = np.where(taken[..., None] >= 0, u_sorted[np.maximum(taken, 0)], 0.0)
        return tally


_FIRST_WINDOW = 6   # pairs per facet tried first for a spare or a replacement view


class KeptViews:
    """Pruning's book of views: per facet the (photo, facet) pairs that hold its views (up to `need`,
    pairwise apart, picked greedily in stop order), so a photo may go when every facet it holds a view
    of has another photo, apart from the facet's other held views, to take its place.

    Each facet keeps a spare: an alive pair, not held, apart from all its held views, found when first
    asked for and kept until the facet's held views change or the spare's photo goes. A spare can take
    any held view's place, so most removal checks are a look-up; only a facet without one is searched
    for a pair apart from the views that stay. The setup (lines of sight, the greedy views) is made
    once and `copy()` shares it between the pruning runs of the same stops."""

    def __init__(self, photos: list[int], positions: np.ndarray, seen_of, centroids: np.ndarray, need: int):
        self.need = int(need)
        self.cos_sep = math.cos(math.radians(MIN_SEPARATION_DEG))
        sight = SightPairs.of(positions, [np.asarray(seen_of(p), dtype=np.int64) for p in photos], centroids)
        self.facet, self.photo, self.line = sight.facet, np.asarray(photos, dtype=np.int64)[sight.photo], sight.line
        n, n_pairs = len(centroids), len(self.facet)
        self.start, self.end = sight.spans(n)
        _, self.held = _greedy_views(self.facet, self.line, self.start, n, self.need, self.cos_sep)
        self.held_count = (self.held >= 0).sum(axis=1)
        # the held views' lines (zero in an empty slot: a zero line is apart from every line)
        self.held_line = np.where(self.held[..., None] >= 0, self.line[np.maximum(self.held, 0)], 0.0)
        # index n_pairs is "none": never alive, never held
        self.alive = np.ones(n_pairs + 1, bool)
        self.alive[n_pairs] = False
        self.is_held = np.zeros(n_pairs + 1, bool)
        self.slot_of = np.zeros(n_pairs + 1, np.int64)
        rows, slots = np.nonzero(self.held >= 0)
        self.is_held[self.held[rows, slots]] = True
        self.slot_of[self.held[rows, slots]] = slots
        self.alive_count = self.end - self.start     # photos still seeing each facet
        self.spare = np.full(n, n_pairs, np.int64)
        self.spare_fresh = np.zeros(n, bool)
        by_photo = np.argsort(self.photo, kind="stable")
        cut = np.searchsorted(self.photo[by_photo], np.asarray(photos, dtype=np.int64))
        ends = np.searchsorted(self.photo[by_photo], np.asarray(photos, dtype=np.int64), side="right")
        self.pairs_of = {p: by_photo[a:b] for p, a, b in zip(photos, cut, ends)}
        self._last: tuple[int, tuple | None] | None = None

    _STATE = ("held", "held_line", "alive", "is_held", "slot_of", "alive_count", "spare", "spare_fresh")

    def copy(self) -> "KeptViews":
        """A fresh book of the same photos (the setup shared, the state of its own)."""
        out = object.__new__(KeptViews)
        out.__dict__.update(self.__dict__)
        for name in self._STATE:
            setattr(out, name, getattr(self, name).copy())
        out._last = None
        return out

    def _candidates(self, f: np.ndarray, window: int | None) -> tuple[np.ndarray, np.ndarray]:
        """(row, pair) of the first `window` (None: all) alive, not held pairs of each facet in `f`."""
        lengths = self.end[f] - self.start[f]
        if window is not None:
            lengths = np.minimum(lengths, window)
        group = np.repeat(np.arange(len(f)), lengths)
        cand = flat_ranges(self.start[f], lengths)
        ok = self.alive[cand] & ~self.is_held[cand]
        return group[ok], cand[ok]

    def _first_apart(self, f: np.ndarray, lines: np.ndarray, window: int | None) -> np.ndarray:
        """Per facet of `f`, its first candidate pair (window as _candidates) apart from every line of
        `lines` (k, need, 3) of the row; n_pairs where none is."""
        group, cand = self._candidates(f, window)
        dots = np.einsum("kcj,kj->kc", lines[group], self.line[cand])
        hits = np.nonzero(~np.any(dots > self.cos_sep, axis=1))[0][::-1]
        first = np.full(len(f), len(self.facet), np.int64)
        first[group[hits]] = cand[hits]       # reversed: each group's first candidate is written last
        return first

    def _search(self, f: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """_first_apart, the first few pairs of each facet first and the rest only where they fail."""
        first = self._first_apart(f, lines, _FIRST_WINDOW)
        todo = np.nonzero(first == len(self.facet))[0]
        if len(todo):
            first[todo] = self._first_apart(f[todo], lines[todo], None)
        return first

    def _replacements(self, photo: int):
        """(facets, slots, replacement pairs) where `photo` holds a view, or None where one would be lost."""
        pairs = self.pairs_of.get(photo, np.zeros(0, np.int64))
        hp = pairs[self.is_held[pairs]]
        f = self.facet[hp]
        if np.any(self.alive_count[f] <= self.held_count[f]):
            return None       # a facet with no photo beyond those holding its views
        stale = np.nonzero(~self.spare_fresh[f] | ~self.alive[self.spare[f]])[0]
        if len(stale):
            fs = f[stale]
            self.spare[fs] = self._search(fs, self.held_line[fs])
            self.spare_fresh[fs] = True
        slot = self.slot_of[hp]
        first = self.spare[f]
        # no spare: a pair apart from the views that stay (it may be near the view that goes)
        miss = np.nonzero(first == len(self.facet))[0]
        if len(miss):
            others = self.held_line[f[miss]].copy()
            others[np.arange(len(miss)), slot[miss]] = 0.0
            first[miss] = self._first_apart(f[miss], others, None)
            if np.any(first[miss] == len(self.facet)):
                return None
        return f, slot, first

    def redundant(self, photo: int) -> bool:
        found = self._replacements(photo)
        self._last = (photo, found)
        return found is not None

    def remove(self, photo: int) -> None:
        found = self._last[1] if self._last is not None and self._last[0] == photo else self._replacements(photo)
        if found is None:
            raise ValueError("removing this photo would lose a view")
        f, slot, first = found
        self.is_held[self.held[f, slot]] = False
        self.held[f, slot] = first
        self.held_line[f, slot] = self.line[first]
        self.is_held[first] = True
        self.slot_of[first] = slot
        self.spare_fresh[f] = False          # their held views changed
        pairs = self.pairs_of.get(photo, np.zeros(0, np.int64))
        self.alive[pairs] = False
        self.alive_count[self.facet[pairs]] -= 1   # (one pair per facet and photo)
        self._last = None


# --- what the pipeline asks of the camera ------------------------------------------------------

def enforce_gimbal(vps, lo_deg: float, hi_deg: float, points_ok) -> tuple[object, int, np.ndarray]:
    """Viewpoints whose direction is pitched outside [lo_deg, hi_deg] are moved, never clipped: about
    their target, at the same distance or a quarter nearer, to the nearest pitch within the limits
    (an upward view comes down and out, a view past straight down cannot occur); a moved pose that
    `points_ok` (points -> bool: clearance and altitude) refuses is dropped. Returns the viewpoints,
    how many were moved, and which of the given ones are kept (bool per viewpoint, so that what is
    booked per viewpoint elsewhere, the ceiling's lowered ones, stays aligned)."""
    pitch = pitch_deg(vps.direction)
    bad = np.nonzero((pitch < lo_deg - 1e-9) | (pitch > hi_deg + 1e-9))[0]
    if len(bad) == 0:
        return vps, 0, np.ones(len(vps), bool)
    out = vps.take(np.arange(len(vps)))
    to_target = out.target[bad] - out.position[bad]
    dist = np.linalg.norm(to_target, axis=1)
    horizontal = to_target[:, :2]
    h_norm = np.linalg.norm(horizontal, axis=1, keepdims=True)
    horizontal = np.where(h_norm > 1e-9 * np.maximum(dist[:, None], 1e-9), horizontal / np.maximum(h_norm, 1e-300),
                          np.array([1.0, 0.0]))
    new_pitch = np.radians(np.clip(pitch[bad], lo_deg, hi_deg))
    d = np.column_stack([horizontal * np.cos(new_pitch)[:, None], np.sin(new_pitch)])
    placed = np.zeros(len(bad), bool)
    for share in (1.0, 0.75):
        todo = np.nonzero(~placed)[0]
        if len(todo) == 0:
            break
        pos = out.target[bad[todo]] - d[todo] * (share * dist[todo])[:, None]
        ok = points_ok(pos)
        out.position[bad[todo[ok]]] = pos[ok]
        out.direction[bad[todo[ok]]] = d[todo[ok]]
        placed[todo[ok]] = True
    keep = np.ones(len(out), bool)
    keep[bad[~placed]] = False
    return out.take(np.nonzero(keep)[0]), int(placed.sum()), keep


def _median_p95(values: np.ndarray) -> dict | None:
    if len(values) == 0:
        return None
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}


def camera_coverage(positions: np.ndarray, seen: list[np.ndarray], vis: CameraVisibility, min_views: int,
                    inspectable: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
    """The plan's coverage by the contract, counted exactly from the photos flown: (the camera's stats,
    covered per facet (min_views separate views), best GSD per facet in mm/px, inf where no photo
    qualifies)."""
    cap = max(3, min_views)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    facets, lines = lines_of_sight(positions, seen, vis.centroids)
    views = distinct_views(facets, lines, len(vis.centroids), cap)
    covered = views >= min_views
    best_gsd = vis.best_gsd_mm(positions, seen)
    best_inc = np.full(len(vis.centroids), np.inf)
    if len(facets):
        cos_inc = np.abs(np.einsum("ij,ij->i", lines, vis.facet_normals[facets]))
        np.minimum.at(best_inc, facets, np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0))))
    stats = {
        "coverage_by_views": {str(k): float((views >= k).mean()) for k in (1, 2, 3)},
        "coverage_inspectable_by_views": {str(k): float((views[inspectable] >= k).mean()) if inspectable.any() else 1.0
                                          for k in (1, 2, 3)},
        "gsd_mm": _median_p95(best_gsd[covered]),
        "incidence_deg": _median_p95(best_inc[covered]),
    }
    return stats, covered, best_gsd
