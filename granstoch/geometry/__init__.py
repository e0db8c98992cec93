"""Geometry layer: the periodic weighted (radical) Delaunay triangulation of a packing and
the edge transitions (CC, VV, CV, VC) of a compression step."""

from .triangulation import Triangulation
from .transitions import CC, CV, KIND_NAMES, VC, VV, EdgeKind, Transitions, kind_codes

__all__ = ["Triangulation", "CC", "CV", "KIND_NAMES", "VC", "VV", "EdgeKind", "Transitions",
           "kind_codes"]
