"""Point features in normalised image coordinates: x = (u - u0) / f', y = (v - v0) / f'.

The same points as `points`, in the units of the image plane at unit depth (Eq. 15.3), so the
error and its stop threshold do not scale with the focal length in pixels. Its interaction
matrix is Eq. 15.3's (`PointFeature(normalized=True)`, with f' = 1 and the principal point at
the origin). Registered here alone: the registry, the parameter table, the validation and the
contract tests pick it up from this module's `FEATURE`.
"""

from __future__ import annotations

from vsexp.features.base import FeatureType, Stack
from vsexp.features.points import PointFeature

FEATURE = FeatureType(
    name="ibvs_normalized", rank=5,
    build=lambda settings, n: Stack([PointFeature(n, normalized=True)]),
    min_points=(3, "three points fix the pose"),
    # the gain of point IBVS; the threshold is point IBVS's 0.5 px at f' = 800 px
    default_gain=0.08, default_eterm=0.5 / 800,
    doc="the target points in normalised image coordinates (Eq. 15.3)")
