"""Offscreen preview of a plan: a numpy z-buffer rasteriser and a minimal PNG encoder (no display, no GL).

Chosen by measurement over matplotlib Agg (painter's algorithm, no depth test, several times slower on
20k triangles) and pyrender/OSMesa (a system GL library and two packages for one picture): see
bench/results/viewer.md. The scene and colours are the viewer page's (api/static/viewer.js).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

COVERED = np.array([46, 160, 67], np.float64)       # green, as the page's
UNCOVERED = np.array([214, 48, 49], np.float64)     # red
UNKNOWN = np.array([150, 150, 150], np.float64)     # no stored coverage
BACKGROUND = np.array([244, 246, 248], np.uint8)
SKELETON = np.array([40, 40, 40], np.uint8)
VIEWPOINT = np.array([255, 196, 0], np.uint8)
# one colour per sortie or branch (cycled), as the page's SORTIE_COLOURS
SORTIES = np.array([[31, 119, 180], [148, 103, 189], [23, 190, 207], [255, 127, 14], [140, 86, 75],
                    [227, 119, 194]], np.uint8)
GAP_FILL = np.array([77, 85, 102], np.uint8)
DETOUR = np.array([255, 127, 14], np.uint8)

ROWS_PER_CHUNK = 400_000     # (triangle, row) pairs per vectorised pass: bounded memory
AZIMUTH_DEG, ELEVATION_DEG = -60.0, 25.0      # the fixed oblique view: from the south-east, above


def view_basis(azimuth_deg: float = AZIMUTH_DEG, elevation_deg: float = ELEVATION_DEG) -> np.ndarray:
    """Rows: screen right, screen up, view direction (into the scene); z is up."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    forward = -eye
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.vstack([right, up, forward])


class Canvas:
    """An RGB image with a depth buffer; points are given in metres and projected orthographically."""

    def __init__(self, width: int, height: int, points_for_fit: np.ndarray, basis: np.ndarray, margin=0.06):
        self.w, self.h, self.basis = width, height, basis
        p = np.asarray(points_for_fit, np.float64) @ basis.T
        lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
        span = np.maximum(hi - lo, 1e-9)
        self.scale = min(width / span[0], height / span[1]) * (1 - 2 * margin)
        self.centre = (lo + hi) / 2
        self.rgb = np.empty((height, width, 3), np.uint8)
        self.rgb[:] = BACKGROUND
        self.depth = np.full(height * width, np.inf)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) metres -> (n, 3): pixel x, pixel y (down), depth (larger is farther)."""
        p = np.asarray(points, np.float64) @ self.basis.T
        x = (p[:, 0] - self.centre[0]) * self.scale + self.w / 2
        y = self.h / 2 - (p[:, 1] - self.centre[1]) * self.scale
        return np.column_stack([x, y, p[:, 2]])

    def triangles(self, vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> None:
        """Fill triangles with per-face RGB (float 0..255), nearest wins. Vectorised by scanline spans:
        each (triangle, pixel row) pair gets the exact run of pixel centres inside it, so the cost is
        the triangles' covered pixels (a large sliver costs its area, not its bounding box)."""
        s = self.project(vertices)[faces]                       # (m, 3 corners, xyz)
        a, b, c = s[:, 0], s[:, 1], s[:, 2]
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        y0 = np.clip(np.ceil(s[:, :, 1].min(axis=1) - 0.5), 0, self.h).astype(np.int64)
        y1 = np.clip(np.floor(s[:, :, 1].max(axis=1) - 0.5) + 1, 0, self.h).astype(np.int64)
        keep = np.flatnonzero((y1 > y0) & (np.abs(area) > 1e-12))
        # depth as a plane over the screen: z = zx * x + zy * y + z0
        e1, e2 = b - a, c - a
        inv = 1.0 / np.where(np.abs(area) > 1e-12, area, 1.0)
        zx = (e1[:, 2] * e2[:, 1] - e2[:, 2] * e1[:, 1]) * inv
        zy = (e2[:, 2] * e1[:, 0] - e1[:, 2] * e2[:, 0]) * inv
        z0 = a[:, 2] - zx * a[:, 0] - zy * a[:, 1]
        rows = (y1 - y0)[keep]
        cum = np.cumsum(rows)
        start = 0
        while start < len(keep):
            before = cum[start - 1] if start else 0
            stop = max(int(np.searchsorted(cum, before + ROWS_PER_CHUNK, side="right")), start + 1)
            tris = keep[start:stop]
            self._spans(tris, s, y0, y1, zx, zy, z0, colours)
            start = stop

    def _spans(self, tris, s, y0, y1, zx, zy, z0, colours) -> None:
        n = (y1 - y0)[tris]
        t = np.repeat(tris, n)
        py = y0[t] + np.arange(len(t)) - np.repeat(np.cumsum(n) - n, n)
        cy = py + 0.5
        # the x range where the row's centre line is inside: intersect with each of the three edges
        lo = np.full(len(t), np.inf)      # empty until an edge crosses the row
        hi = np.full(len(t), -np.inf)
        for i, j in ((0, 1), (1, 2), (2, 0)):
            p, q = s[t, i], s[t, j]
            dy = q[:, 1] - p[:, 1]
            crosses = ((p[:, 1] <= cy) & (cy <= q[:, 1])) | ((q[:, 1] <= cy) & (cy <= p[:, 1]))
            flat = np.abs(dy) < 1e-12
            x = p[:, 0] + (cy - p[:, 1]) * (q[:, 0] - p[:, 0]) / np.where(flat, 1.0, dy)
            # a flat edge on the row contributes its two ends
            xa = np.where(flat, np.minimum(p[:, 0], q[:, 0]), x)
            xb = np.where(flat, np.maximum(p[:, 0], q[:, 0]), x)
            lo = np.where(crosses, np.minimum(lo, xa), lo)
            hi = np.where(crosses, np.maximum(hi, xb), hi)
        valid = lo <= hi
        # pixel centres x + 0.5 within [lo, hi] (a hair wider, so shared edges leave no gaps)
        x0 = np.clip(np.ceil(lo - 0.5 - 1e-6), 0, self.w).astype(np.int64)
        x1 = np.clip(np.floor(hi - 0.5 + 1e-6) + 1, 0, self.w).astype(np.int64)
        width = np.where(valid, np.maximum(x1 - x0, 0), 0)
        k = np.repeat(np.arange(len(t)), width)
        px = x0[k] + np.arange(len(k)) - np.repeat(np.cumsum(width) - width, width)
        tt, yy = t[k], py[k]
        z = zx[tt] * (px + 0.5) + zy[tt] * (yy + 0.5) + z0[tt]
        pix = yy * self.w + px
        np.minimum.at(self.depth, pix, z)
        win = z <= self.depth[pix]
        self.rgb.reshape(-1, 3)[pix[win]] = colours[tt[win]].astype(np.uint8)

    def polyline(self, points: np.ndarray, colour, width: int = 2, bias: float = 0.0, colours=None) -> None:
        """Depth-tested line through `points` (or per-segment `colours`); `bias` metres toward the eye so a
        line on a surface shows."""
        p = self.project(points)
        if len(p) < 2:
            return
        seg = np.diff(p, axis=0)
        n = np.maximum(np.ceil(np.abs(seg[:, :2]).max(axis=1) * 1.5).astype(np.int64), 1)
        idx = np.repeat(np.arange(len(seg)), n)
        f = (np.arange(len(idx)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        q = p[idx] + seg[idx] * f[:, None]
        cols = np.broadcast_to(np.asarray(colour, np.uint8), (len(seg), 3)) if colours is None else colours
        self._dots(q, cols[idx], width / 2, bias)

    def points(self, points: np.ndarray, colour, radius: float = 3.0) -> None:
        p = self.project(points)
        self._dots(p, np.broadcast_to(np.asarray(colour, np.uint8), (len(p), 3)), radius, bias=1.0)

    def _dots(self, q: np.ndarray, cols: np.ndarray, radius: float, bias: float) -> None:
        r = int(np.ceil(radius))
        offsets = [(dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1) if dx * dx + dy * dy <= radius ** 2 + 0.5]
        for dx, dy in offsets:
            x = np.floor(q[:, 0]).astype(np.int64) + dx
            y = np.floor(q[:, 1]).astype(np.int64) + dy
            ok = (x >= 0) & (x < self.w) & (y >= 0) & (y < self.h)
            pix = y[ok] * self.w + x[ok]
            visible = q[ok, 2] - bias <= self.depth[pix]
            self.rgb.reshape(-1, 3)[pix[visible]] = cols[ok][visible]


def shaded_colours(normals: np.ndarray, covered: np.ndarray | None, basis: np.ndarray) -> np.ndarray:
    """Per-face RGB: coverage colour times a two-sided Lambert term (light from behind the viewer's left)."""
    light = -basis[2] + 0.6 * basis[1] - 0.4 * basis[0]
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.abs(normals @ light)
    if covered is None:
        base = np.broadcast_to(UNKNOWN, (len(normals), 3))
    else:
        base = np.where(covered[:, None], COVERED, UNCOVERED)
    return base * shade[:, None]


def render_plan(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, covered: np.ndarray | None,
                document: dict, width: int = 800, height: int = 600) -> np.ndarray:
    """The plan's scene from the fixed oblique view: (height, width, 3) uint8."""
    basis = view_basis()
    path = np.asarray(document.get("path") or np.zeros((0, 3)), np.float64).reshape(-1, 3)
    vps = np.asarray([v["position"] for v in document.get("viewpoints", [])], np.float64).reshape(-1, 3)
    canvas = Canvas(width, height, np.vstack([vertices, path, vps]), basis)
    canvas.triangles(vertices, faces, shaded_colours(normals, covered, basis))
    for curve in document.get("skeleton", {}).get("curves", []):
        canvas.polyline(np.asarray(curve, np.float64).reshape(-1, 3), SKELETON, width=2, bias=1e9)  # seen through
    if len(path) > 1:
        canvas.polyline(path, None, width=2, bias=0.5, colours=segment_colours(document, len(path) - 1))
    canvas.points(vps, VIEWPOINT, radius=3.0)
    detours = [i for i, v in enumerate(document.get("path_viewpoints") or []) if v is None]
    if detours:
        canvas.points(path[detours], DETOUR, radius=2.0)
    return canvas.rgb


def segment_colours(document: dict, segments: int) -> np.ndarray:
    """Per path segment, as the page colours it: by sortie when there are several, else by the skeleton
    branch (curve) of the viewpoint flown last, gap-fill viewpoints in slate."""
    sorties = document.get("sorties") or []
    out = np.broadcast_to(GAP_FILL, (segments, 3)).copy()
    if len(sorties) > 1:
        for s in sorties:
            start, stop = s["path_range"]
            out[start:max(stop - 1, start)] = SORTIES[s["index"] % len(SORTIES)]
        return out
    curves = [v["curve"] for v in document.get("viewpoints", [])]
    curve = -1
    for j, vp in enumerate((document.get("path_viewpoints") or [])[:segments]):
        if vp is not None:
            curve = curves[vp]
        if curve >= 0:
            out[j] = SORTIES[curve % len(SORTIES)]
    return out


def encode_png(rgb: np.ndarray) -> bytes:
    """8-bit RGB PNG, filter 0 on every row (zlib level 6 is fast and small on flat-coloured renders)."""
    h, w, _ = rgb.shape
    raw = np.hstack([np.zeros((h, 1), np.uint8), np.ascontiguousarray(rgb, np.uint8).reshape(h, w * 3)]).tobytes()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
