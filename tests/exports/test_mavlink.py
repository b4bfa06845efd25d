"""QGroundControl .plan (imported by MAVSDK) and MAVLink WPL (loaded by pymavlink's MAVWPLoader):
the documented structure, the mission items, and the round trip within 1 cm."""

from __future__ import annotations

import io
import json
import math
import zipfile

import numpy as np
import pytest
from pymavlink import mavwp

from planner_core.exports import render_exports

from .conftest import ORIGINS, PATH, make_doc, with_two_sorties
from .geo import assert_close_local, egm96_to_ellipsoid, to_local
from .mavsdk_tools import mission_importer

NAV_WAYPOINT, RTL, TAKEOFF, CHANGE_SPEED, GIMBAL, CAPTURE = 16, 20, 22, 178, 1000, 2000


@pytest.fixture(scope="module")
def importer():
    with mission_importer() as mr:
        yield mr


def _write(doc, fmt, tmp_path):
    out = render_exports(doc, [fmt])[fmt]
    path = tmp_path / out.filename
    path.write_bytes(out.content)
    return path


def check_qgc_structure(plan: dict):
    """The .plan structure documented by QGroundControl (dev guide, file_formats/plan)."""
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and isinstance(plan["groundStation"], str)
    m = plan["mission"]
    assert m["version"] == 2 and isinstance(m["firmwareType"], int) and isinstance(m["vehicleType"], int)
    assert m["cruiseSpeed"] > 0 and m["hoverSpeed"] > 0
    lat, lon, alt = m["plannedHomePosition"]
    assert -90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)
    assert m["items"]
    for n, it in enumerate(m["items"], start=1):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == n and it["autoContinue"] is True
        assert isinstance(it["command"], int) and isinstance(it["frame"], int) and len(it["params"]) == 7
        if it["frame"] == 3:
            assert it["AltitudeMode"] == 1 and it["Altitude"] == it["params"][6]
    assert plan["geoFence"]["version"] == 2 and plan["rallyPoints"]["version"] == 2


def test_qgc_plan_imported_by_mavsdk_round_trip(geo_doc, tmp_path, importer):
    path = _write(geo_doc, "plan", tmp_path)
    plan = json.loads(path.read_text())
    check_qgc_structure(plan)
    data = importer.import_qgroundcontrol_mission(str(path))
    items = data.mission_items
    assert [i.seq for i in items] == list(range(len(items)))
    commands = [i.command for i in items]
    assert commands[0] == TAKEOFF and commands[1] == CHANGE_SPEED and commands[-1] == RTL
    wps = [i for i in items if i.command == NAV_WAYPOINT]
    assert len(wps) == len(PATH) and all(i.frame == 3 for i in wps)
    assert commands.count(GIMBAL) == commands.count(CAPTURE) == 4
    home_alt = plan["mission"]["plannedHomePosition"][2]
    lat = np.array([i.x for i in wps]) / 1e7
    lon = np.array([i.y for i in wps]) / 1e7
    h = egm96_to_ellipsoid(lon, lat, home_alt + np.array([i.z for i in wps]))
    p = geo_doc["params"]
    assert_close_local(to_local(lon, lat, h, p["origin"], p["heading_deg"]), PATH)


def test_qgc_golden_yaw_gimbal_and_photos(tmp_path, importer):
    items = importer.import_qgroundcontrol_mission(str(_write(make_doc(ORIGINS["ellipsoid"]), "plan", tmp_path))).mission_items
    wps = [i for i in items if i.command == NAV_WAYPOINT]
    assert wps[0].param4 == pytest.approx(270.0)          # due east of the target: looks west
    assert [w.param1 for w in wps] == [2.0, 0.0, 2.0, 0.0, 2.0, 2.0]   # hover at photos only
    # each photo: gimbal command before the waypoint, capture after it
    seq = [i.command for i in items]
    for k, w in enumerate(items):
        if w.command == CAPTURE:
            assert seq[k - 1] == NAV_WAYPOINT and seq[k - 2] == GIMBAL
    pitches = [i.param1 for i in items if i.command == GIMBAL]
    assert pitches == [0.0, 0.0, -90.0, -45.0]            # above the target looks straight down


def test_wpl_loaded_by_pymavlink_round_trip(geo_doc, tmp_path):
    path = _write(geo_doc, "waypoints", tmp_path)
    assert path.read_text().startswith("QGC WPL 110")
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(path))
    items = [loader.wp(k) for k in range(n)]
    home = items[0]
    assert home.seq == 0 and home.frame == 0 and home.command == NAV_WAYPOINT and home.current == 1
    wps = [i for i in items[1:] if i.command == NAV_WAYPOINT]
    assert len(wps) == len(PATH) and all(w.frame == 3 for w in wps)
    lat, lon = np.array([w.x for w in wps]), np.array([w.y for w in wps])
    h = egm96_to_ellipsoid(lon, lat, home.z + np.array([w.z for w in wps]))
    p = geo_doc["params"]
    assert_close_local(to_local(lon, lat, h, p["origin"], p["heading_deg"]), PATH)
    # the home is the take-off point (20, 0, 0)
    assert_close_local(to_local([home.y], [home.x], egm96_to_ellipsoid(home.y, home.x, home.z), p["origin"],
                                p["heading_deg"]), [[20.0, 0.0, 0.0]])
    assert items[-1].command == RTL


def test_wpl_and_plan_are_the_same_mission(geo_doc, tmp_path):
    plan = json.loads(_write(geo_doc, "plan", tmp_path).read_text())
    loader = mavwp.MAVWPLoader()
    loader.load(str(_write(geo_doc, "waypoints", tmp_path)))
    wpl = [loader.wp(k) for k in range(1, loader.count())]
    assert [i["command"] for i in plan["mission"]["items"]] == [w.command for w in wpl]
    assert [i["frame"] for i in plan["mission"]["items"]] == [w.frame for w in wpl]


def test_several_sorties_give_numbered_missions(geo_doc, tmp_path, importer):
    doc = with_two_sorties(geo_doc)
    for fmt in ("plan", "waypoints"):
        out = render_exports(doc, [fmt])[fmt]
        assert out.media_type == "application/zip"
        z = zipfile.ZipFile(io.BytesIO(out.content))
        assert z.namelist() == [f"mission-01.{fmt}", f"mission-02.{fmt}"]
    z = zipfile.ZipFile(io.BytesIO(render_exports(doc, ["plan"])["plan"].content))
    counts = []
    for name in z.namelist():
        p = tmp_path / name
        p.write_bytes(z.read(name))
        counts.append(sum(i.command == NAV_WAYPOINT for i in importer.import_qgroundcontrol_mission(str(p)).mission_items))
    assert counts == [4, 5]
