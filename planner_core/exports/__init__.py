"""Waypoint files: one registry of export formats, each rendered from the plan document's waypoint table.

    render_exports(plan_doc, ["kml", "plan"]) -> {"kml": Export(...), "plan": Export(...)}

Format names (also the service's /plans/<id>/exports/<format> and the CLI's --formats):
  json       the plan document itself (local frame, metres)
  csv        local-frame waypoints: x, y, z, heading_deg, gimbal_pitch_deg, viewpoint
  geojson    RFC 7946, heights above the WGS84 ellipsoid                     (needs an origin)
  kml        KML 2.2, altitudeMode absolute = metres above EGM96 sea level    (needs an origin)
  kmz        DJI WPML (DJI Pilot 2 / FlightHub 2)                             (needs an origin)
  plan       QGroundControl .plan, altitudes relative to the take-off point   (needs an origin)
  waypoints  MAVLink WPL 110 text, altitudes relative to the take-off point   (needs an origin)
  litchi     Litchi mission CSV, altitudes relative to the take-off point     (needs an origin)
  zip        every format above that the plan can give, in one zip

A format that needs an origin raises InputError(code "origin_required") when asked for by name and
is left out when `formats` is None. Formats flown as one mission per file give a zip of numbered
files when the plan has more than one sortie.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from typing import Callable

from ..errors import InputError
from ..georef import WaypointTable, doc_params, origin_required_error, waypoint_table
from ..params import PlanParams

FILE_STEM = "mission"
ZIP_MEDIA_TYPE = "application/zip"


@dataclass(frozen=True)
class Export:
    format: str
    media_type: str
    filename: str
    content: bytes


@dataclass(frozen=True)
class Exporter:
    """One file format. `render_doc(doc, params)` renders the whole plan; `render_mission(table, mission, params)`
    renders one mission of the waypoint table (formats an app flies one file at a time)."""

    name: str
    media_type: str
    extension: str
    needs_origin: bool
    description: str
    render_doc: Callable[[dict, PlanParams], bytes] | None = None
    render_mission: Callable[[WaypointTable, object, PlanParams], bytes] | None = None
    max_waypoints: int | None = None        # the app's limit per mission, None = no known limit
    stem: str = FILE_STEM                   # file name without extension (unique within the zip of all)

    def export(self, doc: dict, params: PlanParams) -> Export:
        if self.needs_origin and params.origin is None:
            raise origin_required_error(self.name)
        if self.render_doc is not None:
            return Export(self.name, self.media_type, f"{self.stem}.{self.extension}", self.render_doc(doc, params))
        table = waypoint_table(doc, params, require_origin=self.needs_origin)
        for m in table.missions:
            if self.max_waypoints is not None and m.count > self.max_waypoints:
                raise InputError(
                    f"Mission {m.index + 1} has {m.count} waypoints but {self.name} missions take at most "
                    f"{self.max_waypoints}: set max_waypoints_per_mission to {self.max_waypoints} or less and plan again.",
                    code="too_many_waypoints")
        if len(table.missions) == 1:
            content = self.render_mission(table, table.missions[0], params)
            return Export(self.name, self.media_type, f"{self.stem}.{self.extension}", content)
        files = {f"{self.stem}-{m.index + 1:02d}.{self.extension}": self.render_mission(table, m, params)
                 for m in table.missions}
        return Export(self.name, ZIP_MEDIA_TYPE, f"{self.stem}-{self.name}.zip", _zip(files))

    def render(self, doc: dict, params: PlanParams | None = None) -> bytes:
        return self.export(doc, params or doc_params(doc)).content


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, content in files.items():
            # a fixed timestamp keeps the bytes of one plan's export the same on every request
            info = zipfile.ZipInfo(name, date_time=(2000, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, content)
    return buf.getvalue()


FORMATS: dict[str, Exporter] = {}


def register(exporter: Exporter) -> Exporter:
    FORMATS[exporter.name] = exporter
    return exporter


def render_exports(plan_doc: dict, formats: list[str] | None = None, overrides: dict | None = None) -> dict[str, Export]:
    """Render the plan document in the named formats (None: every format the plan can give).

    `overrides` replaces members of the document's params (e.g. an origin given at download time).
    Raises InputError for an unknown format name, or a format that needs an origin the plan lacks.
    """
    params = doc_params(plan_doc, overrides)
    if formats is None:
        names = [n for n, e in FORMATS.items() if params.origin is not None or not e.needs_origin]
    else:
        unknown = [f for f in formats if f not in FORMATS]
        if unknown:
            raise InputError(f"Unknown export format(s) {', '.join(unknown)}; known: {', '.join(FORMATS)}.",
                             code="unknown_format")
        names = list(dict.fromkeys(formats))
    return {n: FORMATS[n].export(plan_doc, params) for n in names}


def _render_zip(doc: dict, params: PlanParams) -> bytes:
    files, left_out = {}, []
    for name, e in FORMATS.items():
        if name == "zip":
            continue
        try:
            out = e.export(doc, params)
        except InputError as err:
            # one format the plan cannot give (no origin, too many waypoints) must not withhold the others
            left_out.append(f"{name}: {err.message}")
            continue
        files[out.filename] = out.content
    if left_out:
        files["NOT-INCLUDED.txt"] = ("Formats left out of this zip:\n" + "\n".join(left_out) + "\n").encode()
    return _zip(files)


# import order is the registry's order
from . import plan_json, csv_local, geojson, kml, dji_wpml, qgc_plan, mavlink_wpl, litchi_csv  # noqa: E402,F401

register(Exporter("zip", ZIP_MEDIA_TYPE, "zip", False, "Every format the plan can give, in one zip.",
                  render_doc=_render_zip, stem="spiral-inspect-exports"))

__all__ = ["FORMATS", "Export", "Exporter", "render_exports", "register"]
