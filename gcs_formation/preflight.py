"""``gcs-formation plan``: a mission checked before anyone arms a vehicle, and its planned
paths for a map (GeoJSON, KML) in latitude/longitude about the mission origin.

The plan is the mission run offline (the same engine ``fly`` flies: law, phases and their
planned transitions, the safety layer, the vehicle models), judged on its true states:
separation in every stretch (each transition on its own), the geofence, the vehicles'
speed limits, and every phase formed. Positions NED [m] in the mission frame (lifted by
``flight.frame_height_m`` above the origin's ground), times mission seconds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np

from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.laws.base import Recording
from gcs_formation.metrics import min_pairwise_separation_m
from gcs_formation.mission.schema import Mission
from gcs_formation.safety import fence_from_config
from gcs_formation.simulators.embedded import DEFAULT_ORIGIN  # a mission without an origin flies there

#: Path points every this many seconds in the map files
MAP_PERIOD_S = 1.0


@dataclass(frozen=True)
class Violation:
    """What is wrong (``what``) and where in the mission (``key``, a key path)."""

    key: str
    what: str

    def __str__(self) -> str:
        return f"{self.key}: {self.what}"


def violations(mission: Mission, rec: Recording, metrics: dict[str, Any]) -> list[Violation]:
    """Every way the planned flight (``rec``, ``metrics`` of the offline run) breaks the
    mission's own limits."""
    out: list[Violation] = []
    d_min_m = mission.safety.min_separation_m
    stretches = _stretches(mission, rec, metrics)
    for k, s in enumerate(stretches):
        sel = (rec.t_s >= s["t_start_s"] - 1e-9) & (rec.t_s <= s["t_end_s"] + 1e-9)
        closest = min_pairwise_separation_m(rec.pos_ned_m[sel])
        if d_min_m is not None and closest < d_min_m:
            out.append(
                Violation(
                    _key(mission, k, s), f"{s['name']}: vehicles {closest:.2f} m apart (< {d_min_m:g} m)"
                )
            )
        if s.get("ended_by") == "timeout":
            out.append(Violation(f"{_key(mission, k, s)}.end", f"{s['name']}: {_timed_out(mission, k // 2)}"))
        if s["kind"] == "phase" and s.get("formation_time_s", metrics.get("formation_time_s")) is None:
            tolerance_m = mission.timing.formation_tolerance_m
            out.append(Violation(_key(mission, k, s), f"{s['name']}: never formed within {tolerance_m:g} m"))
    fence = fence_from_config(mission.safety.geofence)
    if fence is not None:
        outside = fence.breached(rec.pos_ned_m.reshape(-1, 3)).reshape(rec.pos_ned_m.shape[:2])
        if outside.any():
            k, r = np.argwhere(outside)[0]
            out.append(
                Violation(
                    "safety.geofence",
                    f"vehicle {rec.vehicle_ids[r]} outside the fence at t = {rec.t_s[k]:.1f} s",
                )
            )
    speed = np.linalg.norm(rec.vel_ned_m_s, axis=-1)
    for r, v in enumerate(mission.vehicles):
        limit = v.limits.max_speed_m_s
        if limit is not None and speed[:, r].max() > limit + 1e-6:
            out.append(
                Violation(
                    f"vehicles[{r}].limits.max_speed_m_s",
                    f"vehicle {v.id} reaches {speed[:, r].max():.2f} m/s (> {limit:g})",
                )
            )
    return out


def _timed_out(mission: Mission, k: int) -> str:
    """What a phase ended by its ``timeout_s`` had waited for."""
    assert mission.phases is not None
    end = mission.phases[k].end
    if end.leader_reaches_ne_m is not None:
        north, east = end.leader_reaches_ne_m
        return (
            f"the leader never came within {end.within_m:g} m of ({north:g}, {east:g}) m "
            f"before timeout_s ({end.timeout_s:g} s)"
        )
    return f"not formed for {end.formed_for_s:g} s before timeout_s ({end.timeout_s:g} s)"


def _stretches(mission: Mission, rec: Recording, metrics: dict[str, Any]) -> list[dict[str, Any]]:
    """The run's phases and transitions (``metrics["phases"]``), or the whole run as one."""
    return metrics.get("phases") or [
        {"kind": "phase", "name": mission.name, "t_start_s": 0.0, "t_end_s": float(rec.t_s[-1])}
    ]


def _key(mission: Mission, k: int, stretch: dict[str, Any]) -> str:
    """The mission key a stretch belongs to: its phase, or the phase a transition leads into."""
    if mission.phases is None:
        return "formation"
    return f"phases[{(k + 1) // 2}]" if stretch["kind"] == "transition" else f"phases[{k // 2}]"


def planned_paths(mission: Mission, rec: Recording, metrics: dict[str, Any]) -> dict[str, Any]:
    """The flight as GeoJSON: per vehicle and stretch (phase or transition) a LineString of
    (longitude, latitude, altitude AMSL) every :data:`MAP_PERIOD_S`."""
    origin = _origin(mission)
    step = max(1, round(MAP_PERIOD_S / float(np.median(np.diff(rec.t_s))))) if rec.t_s.size > 1 else 1
    stretches = _stretches(mission, rec, metrics)
    features = []
    for s in stretches:
        idx = np.flatnonzero((rec.t_s >= s["t_start_s"] - 1e-9) & (rec.t_s <= s["t_end_s"] + 1e-9))
        idx = np.unique(np.concatenate([idx[::step], idx[-1:]])) if idx.size else idx
        for r, vid in enumerate(rec.vehicle_ids):
            coords = [_lon_lat_alt(rec.pos_ned_m[k, r], mission, origin) for k in idx]
            features.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "LineString", "coordinates": coords},
                    "properties": {
                        "vehicle": vid,
                        "stretch": s["name"],
                        "kind": s["kind"],
                        "t_start_s": s["t_start_s"],
                        "t_end_s": s["t_end_s"],
                    },
                }
            )
    return {"type": "FeatureCollection", "features": features}


def _origin(mission: Mission) -> GeoPoint:
    o = mission.flight.origin
    return DEFAULT_ORIGIN if o is None else GeoPoint(o.lat_deg, o.lon_deg, o.alt_amsl_m)


def _lon_lat_alt(pos_ned_m: np.ndarray, mission: Mission, origin: GeoPoint) -> list[float]:
    lifted = np.asarray(pos_ned_m, dtype=float) - np.array([0.0, 0.0, mission.flight.frame_height_m])
    p = ned_to_geodetic(lifted, origin)
    return [round(p.lon_deg, 8), round(p.lat_deg, 8), round(p.alt_m, 2)]


def write_geojson(paths: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(paths, indent=1) + "\n")


def _mark_name(props: dict[str, Any]) -> str:
    return f"vehicle {props['vehicle']}: {props['stretch']}"


def write_kml(paths: dict[str, Any], path: Path, title: str) -> None:
    """The same paths as KML (Google Earth, QGroundControl's KML import): absolute altitudes."""
    marks = []
    for f in paths["features"]:
        p = f["properties"]
        coords = " ".join(f"{lon},{lat},{alt}" for lon, lat, alt in f["geometry"]["coordinates"])
        marks.append(
            f"<Placemark><name>{escape(_mark_name(p))}</name>"
            f"<LineString><altitudeMode>absolute</altitudeMode><coordinates>{coords}</coordinates>"
            "</LineString></Placemark>"
        )
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
        f"<name>{escape(title)}</name>" + "".join(marks) + "</Document></kml>\n"
    )
