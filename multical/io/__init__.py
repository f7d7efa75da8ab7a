"""File interchange: CSV joints, positions and validation sets."""

from multical.io.csvfiles import (
    read_joints_csv,
    read_validation_csv,
    write_positions_csv,
    write_validation_csv,
)

__all__ = ["read_joints_csv", "read_validation_csv", "write_positions_csv", "write_validation_csv"]
