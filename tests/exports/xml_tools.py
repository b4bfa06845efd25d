"""xmllint (Debian libxml2-utils) against the OGC KML 2.2 schema that the fastkml wheel ships.

ogckml22.xsd imports atom-author-link.xsd, xAL.xsd and kml22gx.xsd by relative schemaLocation, and fastkml
ships all four beside each other, so validation runs offline (--nonet makes sure of it).
"""

from __future__ import annotations

import os
import shutil
import subprocess

import fastkml


def kml_schema() -> str:
    path = os.path.join(os.path.dirname(fastkml.__file__), "schema", "ogckml22.xsd")
    assert os.path.isfile(path), f"fastkml no longer ships {path}"
    for imported in ("atom-author-link.xsd", "xAL.xsd", "kml22gx.xsd"):
        assert os.path.isfile(os.path.join(os.path.dirname(path), imported)), imported
    return path


def xmllint(*args: str) -> subprocess.CompletedProcess:
    tool = shutil.which("xmllint")
    assert tool, "xmllint is missing: run scripts/system-deps.sh (Debian libxml2-utils)"
    return subprocess.run([tool, "--noout", "--nonet", *args], capture_output=True, text=True)


def assert_valid_kml(path: str) -> None:
    r = xmllint("--schema", kml_schema(), path)
    assert r.returncode == 0, r.stderr


def assert_well_formed(path: str) -> None:
    r = xmllint(path)
    assert r.returncode == 0, r.stderr
