"""GeoJSON: GDAL opens it, the round trip through GDAL and pyproj gives the waypoints back within 1 cm."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner_core.exports import render_exports
from planner_core.georef import waypoint_table

from .conftest import PATH, PATH_VIEWPOINTS, with_two_sorties
from .gdal import ogr_rows, ogrinfo_summary, wkt_line, wkt_point
from .geo import assert_close_local, egm96_to_ellipsoid, to_local


@pytest.fixture
def geojson_file(geo_doc, tmp_path):
    out = render_exports(geo_doc, ["geojson"])["geojson"]
    assert out.media_type == "application/geo+json" and out.filename.endswith(".geojson")
    path = tmp_path / out.filename
    path.write_bytes(out.content)
    return path


def test_rfc7946_shape(geojson_file):
    fc = json.loads(geojson_file.read_text())
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    points = [f for f in fc["features"] if f["properties"]["kind"] == "waypoint"]
    line = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert len(line) == 1 and len(line[0]["geometry"]["coordinates"]) == len(PATH)
    assert [p["properties"]["index"] for p in points] == list(range(len(PATH)))
    assert [p["properties"]["viewpoint"] for p in points] == PATH_VIEWPOINTS
    for p in points:
        assert set(p["properties"]) >= {"index", "viewpoint", "heading_deg", "gimbal_pitch_deg", "action",
                                        "alt_takeoff", "alt_egm96"}
    # at least 8 decimals of degrees
    raw = geojson_file.read_text()
    assert json.loads(raw)  # valid JSON
    lon = points[1]["geometry"]["coordinates"][0]
    assert len(repr(lon).split(".")[1]) >= 8


def test_gdal_round_trip(geojson_file, geo_doc):
    assert "Feature Count: " in ogrinfo_summary(str(geojson_file), "GeoJSON")
    rows = ogr_rows(str(geojson_file))
    pts = [r for r in rows if r["kind"] == "waypoint"]
    lon, lat, h = np.array([wkt_point(r["WKT"]) for r in pts]).T
    p = geo_doc["params"]
    assert_close_local(to_local(lon, lat, h, p["origin"], p["heading_deg"]), PATH)
    # alt_egm96 is the same place's height above sea level
    assert_close_local(to_local(lon, lat, egm96_to_ellipsoid(lon, lat, [float(r["alt_egm96"]) for r in pts]),
                                p["origin"], p["heading_deg"]), PATH)
    line = wkt_line(next(r for r in rows if r["kind"] == "path")["WKT"])
    lon, lat, h = np.array(line).T
    assert_close_local(to_local(lon, lat, h, p["origin"], p["heading_deg"]), PATH)
    assert [float(r["heading_deg"]) for r in pts] == pytest.approx(list(waypoint_table(geo_doc).heading_deg), abs=0.01)


def test_sorties_are_lines_of_their_own(geo_doc, tmp_path):
    fc = json.loads(render_exports(with_two_sorties(geo_doc), ["geojson"])["geojson"].content)
    lines = [f for f in fc["features"] if f["properties"]["kind"] == "path"]
    assert [f["properties"]["mission"] for f in lines] == [1, 2]
    assert [len(f["geometry"]["coordinates"]) for f in lines] == [4, 5]
    takeoff = [f for f in fc["features"] if f["properties"]["kind"] == "takeoff"]
    assert len(takeoff) == 1 and takeoff[0]["properties"]["alt_takeoff"] == 0.0
