"""Image features: each type measures s from the observed target points, gives its interaction
matrix L (ds/dt = L v) and the error s* - s.

Every feature offers the same small contract, so the control laws and the engine never name a
feature type:

- `size`: the length m of its feature vector;
- `measure(obs, cam)`: its `Measurement` (`features.base`), a `Batch` holding s (B, m) and
  whatever else its interaction matrix needs, from an `Observation` and the controller's
  camera model;
- `depth_true(obs)` / `depth_constant(Z)`: the 3-D information its interaction matrix needs;
- `interaction(meas, depth, cam)`: L (B, m, 6) from that measurement;
- `error(s_star, s)`: (B, m), a subtraction unless the geometry needs more (angles wrap).

Each feature type's module declares the type itself in one `FeatureType` record (`FEATURE`),
which `features.registry` collects: adding a feature type is adding a module (see
`features.normalized`, a type that lives in its module alone).
"""

from vsexp.features.base import Feature, Measurement, Observation, Stack
from vsexp.features.ellipses import EllipseFeature
from vsexp.features.lines import LineFeature
from vsexp.features.photometric import PhotometricFeature
from vsexp.features.points import PointFeature

__all__ = ["EllipseFeature", "Feature", "LineFeature", "Measurement", "Observation",
           "PhotometricFeature", "PointFeature", "Stack"]
