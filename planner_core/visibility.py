"""Stage 5, visibility: which facets each viewpoint sees (the paper's section 3.3.2 definition).

A facet is visible from a viewpoint when all three of its vertices lie inside the viewing cone
(half-angle fov/2 about the view direction, at most max_range away) and the segment from the
viewpoint to each vertex is unoccluded. Visibility is computed per vertex (each vertex ray is cast
once however many facets share it) and kept sparse: one sorted facet-index array per viewpoint.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from .raycast import RayCaster


class VisibilityModel:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray, caster: RayCaster, fov_deg: float, max_range: float):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.caster = caster
        self.cos_half = float(np.cos(np.radians(fov_deg) / 2.0))
        self.max_range = float(max_range)
        n_f, n_v = len(self.faces), len(self.vertices)
        # facet x vertex incidence: a facet is seen when its row sums to 3 over seen vertices
        self.incidence = sparse.csr_matrix(
            (np.ones(3 * n_f, dtype=np.int8), (np.repeat(np.arange(n_f), 3), self.faces.ravel())), shape=(n_f, n_v))
        self.incidence_t = self.incidence.T.tocsr()
        # rays stop this far short of the vertex so its own facets do not occlude it
        self.end_margin = 1e-5 * caster.extent
        self.rays_cast = 0

    @property
    def n_facets(self) -> int:
        return len(self.faces)

    def visible_vertices(self, position: np.ndarray, direction: np.ndarray, only: np.ndarray | None = None) -> np.ndarray:
        """Indices of the vertices seen from `position` looking along `direction` (among `only`, a
        sorted index array, when given)."""
        verts = self.vertices if only is None else self.vertices[only]
        rel = verts - position
        dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        along = rel @ direction
        cand = np.nonzero((dist <= self.max_range) & (along >= self.cos_half * dist) & (dist > 0))[0]
        if only is not None:
            cand = only[cand]
        if len(cand) == 0:
            return cand
        self.rays_cast += len(cand)
        occ = self.caster.occluded(np.broadcast_to(position, (len(cand), 3)), self.vertices[cand], self.end_margin)
        return cand[~occ]

    def visible_facets(self, positions: np.ndarray, directions: np.ndarray,
                       among: np.ndarray | None = None) -> list[np.ndarray]:
        """One sorted array of facet indices per viewpoint; with `among` (facet indices), only those of
        these facets that are seen (rays are cast to their vertices only)."""
        only = None if among is None else np.unique(self.faces[among].ravel())
        out = []
        for p, d in zip(np.atleast_2d(positions), np.atleast_2d(directions)):
            seen_v = self.visible_vertices(p, d, only)
            if len(seen_v) == 0:
                out.append(np.zeros(0, dtype=np.int64))
                continue
            mask = np.zeros(len(self.vertices), dtype=np.int8)
            mask[seen_v] = 1
            if among is None:
                out.append(np.nonzero(self.incidence @ mask == 3)[0])
            else:
                out.append(np.sort(among[mask[self.faces[among]].sum(axis=1) == 3]))
        return out


def coverage_counts(seen: list[np.ndarray], n_facets: int) -> np.ndarray:
    """How many viewpoints see each facet."""
    if not seen:
        return np.zeros(n_facets, dtype=np.int64)
    return np.bincount(np.concatenate(seen), minlength=n_facets) if sum(len(s) for s in seen) else np.zeros(n_facets, np.int64)
