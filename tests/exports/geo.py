"""Independent conversions back to the mesh frame for the round-trip tests.

Not the code under test: WGS84 -> ECEF through PROJ's EPSG:4979 -> EPSG:4978, the east-north-up rotation
written out here, and EGM96 through PROJ's EPSG database (only_best, so a missing grid fails).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pyproj
from pyproj import Transformer

pyproj.datadir.append_data_dir("/usr/share/proj")


@functools.lru_cache(maxsize=None)
def _to_ecef():
    return Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


@functools.lru_cache(maxsize=None)
def _to_egm96():
    return Transformer.from_crs("EPSG:4979", "EPSG:4326+5773", always_xy=True, only_best=True)


def geoid_n(lon, lat) -> np.ndarray:
    lon, lat = np.atleast_1d(lon).astype(float), np.atleast_1d(lat).astype(float)
    return -np.asarray(_to_egm96().transform(lon, lat, np.zeros_like(lon))[2])


def egm96_to_ellipsoid(lon, lat, alt) -> np.ndarray:
    return np.asarray(alt, dtype=float) + geoid_n(lon, lat)


def origin_h_ellipsoid(origin: dict) -> float:
    if origin["alt_datum"] == "ellipsoid":
        return float(origin["alt"])
    return float(egm96_to_ellipsoid(origin["lon"], origin["lat"], origin["alt"])[0])


def to_local(lon, lat, h_ellipsoid, origin: dict, heading_deg: float) -> np.ndarray:
    """WGS84 (deg, deg, m above the ellipsoid) -> mesh frame metres (+y at bearing heading_deg)."""
    t = _to_ecef()
    x, y, z = (np.asarray(a, dtype=float) for a in t.transform(np.atleast_1d(lon), np.atleast_1d(lat), np.atleast_1d(h_ellipsoid)))
    x0, y0, z0 = t.transform(origin["lon"], origin["lat"], origin_h_ellipsoid(origin))
    lam, phi = math.radians(origin["lon"]), math.radians(origin["lat"])
    d = np.stack([x - x0, y - y0, z - z0])
    e = -math.sin(lam) * d[0] + math.cos(lam) * d[1]
    n = -math.sin(phi) * math.cos(lam) * d[0] - math.sin(phi) * math.sin(lam) * d[1] + math.cos(phi) * d[2]
    u = math.cos(phi) * math.cos(lam) * d[0] + math.cos(phi) * math.sin(lam) * d[1] + math.sin(phi) * d[2]
    th = math.radians(heading_deg)
    # mesh +y = (sin th, cos th) in (east, north), mesh +x = (cos th, -sin th)
    mx = e * math.cos(th) - n * math.sin(th)
    my = e * math.sin(th) + n * math.cos(th)
    return np.stack([mx, my, u], axis=1)


def assert_close_local(got, want, tol_m: float = 0.01):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, (got.shape, want.shape)
    horiz = np.hypot(*(got[:, :2] - want[:, :2]).T)
    vert = np.abs(got[:, 2] - want[:, 2])
    assert horiz.max() < tol_m, f"horizontal error {horiz.max():.4f} m"
    assert vert.max() < tol_m, f"vertical error {vert.max():.4f} m"
