"""KML 2.2: valid against the OGC schema, opened by both GDAL KML drivers, read by fastkml, round trip within 1 cm."""

from __future__ import annotations

import numpy as np
import pytest
from fastkml import kml

from planner_core.exports import render_exports

from .conftest import ORIGINS, PATH, make_doc, with_two_sorties
from .gdal import kml_drivers, ogr_rows, ogrinfo_summary, wkt_line, wkt_point
from .geo import assert_close_local, egm96_to_ellipsoid, to_local
from .xml_tools import assert_valid_kml


def _write(doc, tmp_path):
    out = render_exports(doc, ["kml"])["kml"]
    assert out.media_type == "application/vnd.google-earth.kml+xml"
    path = tmp_path / out.filename
    path.write_bytes(out.content)
    return path


def test_valid_against_the_ogc_schema(geo_doc, tmp_path):
    assert_valid_kml(str(_write(geo_doc, tmp_path)))
    assert_valid_kml(str(_write(with_two_sorties(geo_doc), tmp_path)))


def test_both_gdal_kml_drivers_round_trip(geo_doc, tmp_path):
    path = str(_write(geo_doc, tmp_path))
    drivers = kml_drivers()
    assert "KML" in drivers
    p = geo_doc["params"]
    for driver in drivers:
        ogrinfo_summary(path, driver)
        rows = ogr_rows(path, driver)
        pts = [wkt_point(r["WKT"]) for r in rows if r["WKT"].startswith("POINT") and r["Name"] != "Take-off"]
        lon, lat, alt = np.array(pts).T
        # absolute altitudes are above EGM96 sea level
        assert_close_local(to_local(lon, lat, egm96_to_ellipsoid(lon, lat, alt), p["origin"], p["heading_deg"]), PATH)
        line = np.array(wkt_line(next(r["WKT"] for r in rows if r["WKT"].startswith("LINESTRING"))))
        lon, lat, alt = line.T
        assert_close_local(to_local(lon, lat, egm96_to_ellipsoid(lon, lat, alt), p["origin"], p["heading_deg"]), PATH)


def test_fastkml_reads_cameras_and_extended_data(tmp_path):
    doc = make_doc(ORIGINS["ellipsoid"])
    k = kml.KML.parse(str(_write(doc, tmp_path)))
    folder = next(f for f in k.features[0].features if type(f).__name__ == "Folder")
    marks = [pm for pm in folder.features if pm.view is not None]
    assert len(marks) == len(PATH)
    data = [{d.name: d.value for d in pm.extended_data.elements} for pm in marks]
    assert [d.get("viewpoint") for d in data] == ["0", None, "1", None, "2", "3"]
    assert [d.get("action") for d in data] == ["photo", None, "photo", None, "photo", "photo"]
    # golden: due east of the target looks west, level; above it looks straight down (tilt 0)
    assert marks[0].view.heading == pytest.approx(270.0) and marks[0].view.tilt == pytest.approx(90.0)
    assert marks[4].view.tilt == pytest.approx(0.0)
    assert marks[5].view.heading == pytest.approx(90.0) and marks[5].view.tilt == pytest.approx(45.0)
    assert all(str(pm.view.altitude_mode.value) == "absolute" for pm in marks)
    alt = np.array([float(d["alt_egm96"]) for d in data])
    assert np.allclose([pm.view.altitude for pm in marks], alt, atol=1e-3)
    assert np.allclose([float(d["alt_takeoff"]) for d in data], np.asarray(PATH)[:, 2], atol=0.01)
