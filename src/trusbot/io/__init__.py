"""Files: measurement CSVs and the calibration JSON, validated on read, atomic on write."""

from .atomic import write_bytes_atomic, write_text_atomic
from .calibration_file import (SCHEMA, CalibrationSource, LoadedCalibration, calibration_from_dict,
                               calibration_to_dict, load_calibration, read_calibration,
                               write_calibration)
from .fiducials import FIDUCIAL_COLUMNS, FiducialData, read_fiducials_csv, write_fiducials_csv
from .geometry_file import read_geometry
from .measurements import (ASSEMBLY_COLUMNS, NEEDLE_COLUMNS, PROBE_COLUMNS, STAGE_COLUMNS, AssemblyData,
                           NeedleData, ProbeData, StageData, check_stage_tag, measurement_tags,
                           read_assembly_csv, read_needle_csv, read_probe_csv, read_stage_csv,
                           write_assembly_csv, write_needle_csv, write_probe_csv, write_stage_csv)
from .provenance import (DataRecord, Provenance, check_robot, check_robot_id, config_robot_id, data_record,
                         geometry_sha256)
from .protocol_file import StagePoses, read_stage_poses, stage_pose_columns
from .table import TAG_PREFIX, Column, Table, format_table, parse_table, read_table, write_table

__all__ = [
    "write_text_atomic", "write_bytes_atomic", "SCHEMA", "read_calibration", "write_calibration",
    "CalibrationSource", "LoadedCalibration", "load_calibration",
    "calibration_from_dict", "calibration_to_dict", "STAGE_COLUMNS", "ASSEMBLY_COLUMNS", "Table",
    "read_table", "parse_table", "format_table", "write_table", "StageData", "AssemblyData",
    "read_stage_csv", "read_assembly_csv", "write_stage_csv", "write_assembly_csv", "Column",
    "TAG_PREFIX", "measurement_tags", "check_stage_tag",
    "PROBE_COLUMNS", "NEEDLE_COLUMNS", "ProbeData", "NeedleData", "read_probe_csv", "read_needle_csv",
    "write_probe_csv", "write_needle_csv",
    "StagePoses", "read_stage_poses", "stage_pose_columns",
    "Provenance", "DataRecord", "data_record", "geometry_sha256", "config_robot_id", "check_robot_id",
    "check_robot",
    "FIDUCIAL_COLUMNS", "FiducialData", "read_fiducials_csv", "write_fiducials_csv",
    "read_geometry",
]
