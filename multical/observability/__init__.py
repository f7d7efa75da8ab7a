"""Observability indices O1-O5 of identification Jacobians."""

from multical.observability.indices import (
    Observability,
    observability,
    observability_from_singular_values,
)

__all__ = ["Observability", "observability", "observability_from_singular_values"]
