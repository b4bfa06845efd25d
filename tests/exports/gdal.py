"""GDAL's command line tools (Debian gdal-bin) as the third-party reader of GeoJSON, KML and WPML.

Missing tools fail the tests (scripts/system-deps.sh installs them); they are never skipped.
"""

from __future__ import annotations

import csv
import io
import os
import re
import shutil
import subprocess


def _tool(name: str) -> str:
    path = shutil.which(name)
    assert path, f"{name} is missing: run scripts/system-deps.sh (Debian gdal-bin)"
    return path


def kml_drivers() -> list[str]:
    """The KML drivers this GDAL has: KML always, LIBKML when GDAL was built with libkml."""
    out = subprocess.run([_tool("ogrinfo"), "--formats"], capture_output=True, text=True, check=True).stdout
    return [d for d in ("LIBKML", "KML") if re.search(rf"^\s*{d} -vector-", out, re.M)]


def _env(driver: str | None) -> dict:
    env = dict(os.environ)
    if driver == "KML":
        env["GDAL_SKIP"] = "LIBKML"     # LIBKML is preferred when both exist: skip it to get the KML driver
    elif driver == "LIBKML":
        env["GDAL_SKIP"] = "KML"
    return env


def ogrinfo_summary(path: str, driver: str | None = None) -> str:
    """`ogrinfo -ro -al -so`: fails unless GDAL opens the file; returns the summary text."""
    r = subprocess.run([_tool("ogrinfo"), "-ro", "-al", "-so", path], capture_output=True, text=True, env=_env(driver))
    assert r.returncode == 0, r.stderr
    if driver:
        assert f"using driver `{driver}'" in r.stdout, r.stdout[:500]
    return r.stdout


def ogr_rows(path: str, driver: str | None = None, layer: str | None = None) -> list[dict]:
    """Every feature of the file as a dict of its fields, with `WKT` the geometry, read by ogr2ogr."""
    cmd = [_tool("ogr2ogr"), "-f", "CSV", "/vsistdout/", path, "-lco", "GEOMETRY=AS_WKT"]
    if layer:
        cmd.append(layer)
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(driver))
    assert r.returncode == 0, r.stderr
    # several layers write several CSV headers one after the other
    rows, header = [], None
    for rec in csv.reader(io.StringIO(r.stdout)):
        if rec and rec[0] == "WKT":
            header = rec
            continue
        if header and rec:
            rows.append(dict(zip(header, rec)))
    return rows


def wkt_point(wkt: str) -> tuple[float, float, float]:
    m = re.fullmatch(r"POINT Z \(([-\d.e+]+) ([-\d.e+]+) ([-\d.e+]+)\)", wkt.strip())
    assert m, wkt
    return tuple(float(v) for v in m.groups())


def wkt_line(wkt: str) -> list[tuple[float, float, float]]:
    m = re.fullmatch(r"LINESTRING Z \((.*)\)", wkt.strip())
    assert m, wkt
    return [tuple(float(v) for v in p.split()) for p in m.group(1).split(",")]
