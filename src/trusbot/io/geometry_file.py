"""The geometry file (TOML): the designed robot, as :class:`~trusbot.params.RobotGeometry` reads it.

Sections ``[top]``, ``[bottom]`` (``r_mm``, ``d1_mm``, ``d2_mm``, ``delta_min_deg``,
``delta_max_deg``), ``[assembly]`` (``z_t_mm``, ``z_b_mm``), ``[needle]`` (``insertion_min_mm``,
``insertion_max_mm``, ``tip_distance_mm``), ``[probe]`` (``axis_x_mm``, ``axis_y_mm``,
``tip_z_mm``, ``sagittal_offset_mm``, ``transverse_offset_mm``, ``rotation_min_deg``,
``rotation_max_deg``, ``translation_min_mm``, ``translation_max_mm``), ``[planning]``
(``max_tilt_deg``, ``insertion_plane_z_mm``, ``min_singularity_margin_deg``), and ``[robot]``
``id``, the robot's name (not geometry: :func:`trusbot.io.config_robot_id`). Missing keys keep
the design's values; an unknown section or key, a value that is not a number, or a geometry the
dataclasses refuse (an implausible or impossible mechanism) is a
:class:`~trusbot.errors.DataFileError` naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..errors import ConfigError, DataFileError
from ..params import NeedleDriverGeometry, ProbeGeometry, RobotGeometry, StageGeometry
from .provenance import robot_id_from_mapping
from .reading import load_toml

__all__ = ["GEOMETRY_KEYS", "read_geometry", "geometry_from_mapping"]

#: The keys each section of a geometry file may hold (``[robot]`` aside).
GEOMETRY_KEYS: dict[str, frozenset[str]] = {
    "top": frozenset({"r_mm", "d1_mm", "d2_mm", "delta_min_deg", "delta_max_deg"}),
    "bottom": frozenset({"r_mm", "d1_mm", "d2_mm", "delta_min_deg", "delta_max_deg"}),
    "assembly": frozenset({"z_t_mm", "z_b_mm"}),
    "needle": frozenset({"insertion_min_mm", "insertion_max_mm", "tip_distance_mm"}),
    "probe": frozenset({"axis_x_mm", "axis_y_mm", "tip_z_mm", "sagittal_offset_mm",
                        "transverse_offset_mm", "rotation_min_deg", "rotation_max_deg",
                        "translation_min_mm", "translation_max_mm"}),
    "planning": frozenset({"max_tilt_deg", "insertion_plane_z_mm", "min_singularity_margin_deg"}),
}


def read_geometry(path: str | Path) -> RobotGeometry:
    """Load a geometry from the TOML file at ``path``; missing keys keep their defaults.

    A :class:`~trusbot.errors.DataFileError` if the file is unreadable or not TOML
    (:func:`~trusbot.io.reading.load_toml`) or its contents are refused
    (:func:`geometry_from_mapping`, which gives the returned :class:`RobotGeometry`).
    """
    path = Path(path)
    return geometry_from_mapping(load_toml(path, what="geometry file"), source=str(path))


def geometry_from_mapping(data: dict[str, Any], source: str = "<geometry>") -> RobotGeometry:
    """The geometry a geometry file's contents describe (lengths mm, angles in degrees).

    Parameters
    ----------
    data : dict
        ``{section: {key: number}}`` as :data:`GEOMETRY_KEYS` lists them, plus ``[robot]``.
    source : str
        What the messages name (the file's path).

    Returns
    -------
    RobotGeometry

    Raises
    ------
    DataFileError
        An unknown section or key, a value that is not a number, a ``[robot]`` refused by
        :func:`~trusbot.io.provenance.robot_id_from_mapping`, or a geometry refused by the
        dataclasses (its :class:`~trusbot.errors.ConfigError` message, naming ``source``).
    """
    known = GEOMETRY_KEYS
    try:  # [robot] id: the robot's name, not geometry, but checked on every read of the file
        robot_id_from_mapping(data, source)
    except ConfigError as exc:
        raise DataFileError(source, str(exc).removeprefix(f"{source}: "), column="robot") from None
    for section, body in data.items():
        if section == "robot":
            continue
        if section not in known:
            raise DataFileError(source, f"unknown section [{section}]; known: {', '.join([*known, 'robot'])}")
        if not isinstance(body, dict):
            raise DataFileError(source, f"[{section}] must be a table")
        for key, value in body.items():
            if key not in known[section]:
                raise DataFileError(source, f"unknown key '{key}' in [{section}]; "
                                    f"known: {', '.join(sorted(known[section]))}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise DataFileError(source, f"[{section}] {key} = {value!r} is not a number")

    def get(section: str, key: str, default: float) -> float:
        return float(data.get(section, {}).get(key, default))

    def stage(name: str) -> StageGeometry:
        d = StageGeometry()
        lo, hi = (math.degrees(v) for v in d.delta_limits_rad)
        return StageGeometry(
            r_mm=get(name, "r_mm", d.r_mm), d1_mm=get(name, "d1_mm", d.d1_mm),
            d2_mm=get(name, "d2_mm", d.d2_mm),
            delta_limits_rad=(math.radians(get(name, "delta_min_deg", lo)),
                              math.radians(get(name, "delta_max_deg", hi))))

    n, p, g = NeedleDriverGeometry(), ProbeGeometry(), RobotGeometry()
    try:
        return RobotGeometry(
            top=stage("top"), bottom=stage("bottom"),
            z_t_mm=get("assembly", "z_t_mm", g.z_t_mm),
            z_b_mm=get("assembly", "z_b_mm", g.z_b_mm),
            needle=NeedleDriverGeometry(
                insertion_limits_mm=(get("needle", "insertion_min_mm", n.insertion_limits_mm[0]),
                                     get("needle", "insertion_max_mm", n.insertion_limits_mm[1])),
                tip_distance_mm=get("needle", "tip_distance_mm", n.tip_distance_mm)),
            probe=ProbeGeometry(
                axis_xy_mm=(get("probe", "axis_x_mm", p.axis_xy_mm[0]),
                            get("probe", "axis_y_mm", p.axis_xy_mm[1])),
                tip_z_mm=get("probe", "tip_z_mm", p.tip_z_mm),
                sagittal_offset_mm=get("probe", "sagittal_offset_mm", p.sagittal_offset_mm),
                transverse_offset_mm=get("probe", "transverse_offset_mm", p.transverse_offset_mm),
                rotation_limits_rad=(
                    math.radians(get("probe", "rotation_min_deg", math.degrees(p.rotation_limits_rad[0]))),
                    math.radians(get("probe", "rotation_max_deg", math.degrees(p.rotation_limits_rad[1])))),
                translation_limits_mm=(get("probe", "translation_min_mm", p.translation_limits_mm[0]),
                                       get("probe", "translation_max_mm", p.translation_limits_mm[1]))),
            max_tilt_rad=math.radians(get("planning", "max_tilt_deg", math.degrees(g.max_tilt_rad))),
            insertion_plane_z_mm=get("planning", "insertion_plane_z_mm", g.insertion_plane_z_mm),
            min_singularity_margin_rad=math.radians(get(
                "planning", "min_singularity_margin_deg", math.degrees(g.min_singularity_margin_rad))),
        )
    except ConfigError as exc:
        raise DataFileError(source, str(exc)) from None
