"""Exporting a calibrated model: JSON / YAML parameter sets and URDF (see docs/models.md)."""

from multical.export.params import PARAMETERS_FORMAT, parameter_set, write_parameters
from multical.export.urdf import urdf_string, write_urdf

__all__ = ["PARAMETERS_FORMAT", "parameter_set", "urdf_string", "write_parameters", "write_urdf"]
