"""Image moments of a planar region (exercise 9c; Chaumette 2004): the target is a polygon, the
target points its vertices in order, and the features are moments of the region it bounds.

Measurement. A plane's polygon projects to the polygon of its projected vertices, so its image
moments are exact functions of the vertices' normalised coordinates (Green's theorem:
`geometry.polygon`); `render.polygon` draws the same region, and its `cv2.moments` agree
with these to quantisation (`tests/test_region.py`). From the raw moments m_pq, the area
a = m00, the centroid x_g = m10 / a, y_g = m01 / a and the central moments μ_pq.

From the image (region.source = "image"), the rendered region goes through the textured
renderer's image formation (`render.formation`: illumination gain and offset, an occluding
patch, defocus blur, noise, saturation and 8-bit quantisation; the region is 255 grey levels on
0), and the moments are those of the formed grey image, intensity-weighted, as `cv2.moments`
of it: that keeps the antialiased edge's sub-pixel information (binary pixels cost ten times
the error, `tests/test_region.py`), a blur keeps the area and the centroid (its kernel is
normalised and symmetric) and adds its σ² to the normalised second moments, and noise, zero
mean, averages out over the pixels. What it does not survive is an illumination change: a gain
scales every moment (the area, so a_n, reads a depth off by 1 / sqrt(gain)) and an offset adds
the whole image's moments. `region.threshold` measures the binary region above a grey level
instead, on which a gain or an offset that keeps the threshold between the two levels has no
effect, at the cost of the antialiasing. The desired moments are measured the same way, at the
desired view.

The equivalent ellipse (exercise 9c, Eq. 15.15). The ellipse with the region's area, centroid
and second moments has the inertia matrix J = [[μ20, μ11], [μ11, μ02]] / a (the normalised
moments n_pq = μ_pq / a): a solid ellipse of semi-axes (A, B) has n20 = A² / 4 along its
major axis, so with λ1 >= λ2 the eigenvalues of J,

    A = 2 sqrt(λ1),  B = 2 sqrt(λ2),  α = ½ atan2(2 μ11, μ20 - μ02)  (the major axis's angle),

λ = (μ20 + μ02 ± sqrt((μ20 - μ02)² + 4 μ11²)) / (2a), and the ellipse is the set of points x with
(x - x_g)ᵀ J⁻¹ (x - x_g) = 4. Written as Eq. 15.15's conic x² + E1 y² - 2 E2 xy + 2 E3 x + 2 E4 y
+ E5 = 0 (divided by J⁻¹'s first entry, n02 / det J):

    E1 = n20 / n02,  E2 = n11 / n02,  E3 = -x_g + E2 y_g,  E4 = -E1 y_g + E2 x_g,
    E5 = x_g² + E1 y_g² - 2 E2 x_g y_g - 4 det J / n02

(`ellipse_of`; `tests/test_region.py` checks it against `features.ellipses.fit_conic` of the
boundary of a solid ellipse, a polygon of 2000 vertices).

Features (`region.features`): "six", s = (x_n, y_n, a_n, r1, r2, α); "ellipse", the
equivalent ellipse's four, s = (x_n, y_n, a_n, α); or "conic", the equivalent ellipse as
Eq. 15.15's five parameters s = (E1, ..., E5) (exercise 9c's "ellipse feature visual servo":
the same information as the four and the ellipse's elongation, which the tilt changes only
to second order at a facing view):

- x_n = a_n x_g, y_n = a_n y_g and a_n = sqrt(A / a), A the polygon's own area on its plane (m²,
  the same in every frame), so that a_n is the depth Z of any view facing the target (Chaumette
  2004's Z* sqrt(a* / a) at a facing goal; Tahri and Chaumette 2005's x_n, y_n);
- α = ½ atan2(2 μ11, μ20 - μ02), the equivalent ellipse's orientation, defined modulo π (its
  error wraps), undefined for a region with μ20 = μ02 and μ11 = 0 (a square, a disc);
- r1 = I2 / a⁵ and r2 = I3 / a⁵ from the third-order rotation invariants I2 = (μ30 - 3 μ12)² +
  (3 μ21 - μ03)², I3 = (μ30 + μ12)² + (μ21 + μ03)² (Hu's, as Chaumette 2004 writes them),
  divided by a⁵ because a region's μ_pq scales as the (p + q + 2)-th power of the image scale:
  invariant to translation, rotation about the optical axis and scale, they move with the
  rotations about x and y. This pair is this module's choice among Chaumette's ratios of
  invariants (his own for the region case need moments of order five).

Axes. The ellipse's four features cannot fix six axes: their 4 × 6 matrix leaves a plane of
twists unseen, which near a facing view is the camera orbiting the target about axes through
its centroid parallel to the image plane (vx ≈ -Z wy, vy ≈ Z wx: the centroid moves with wy as
with vx, the area hardly changes with either) with the turn about the optical axis that keeps
α (at this module's test polygon, 1 m away: (-0.65, 0.23, 0.03, 0.20, 0.62, -0.32) and
(0.22, 0.69, 0.01, 0.65, -0.21, 0.07)). So wx and wy are not observable apart from the
translations from moments of order two, and "ellipse" is servoed with controller.axes = [vx,
vy, vz, wz], wx and wy left free (exactly zero: the camera keeps its start's tilt); on all six
axes the law's minimum-norm step moves along that plane as far as it pays, and ends tilted
still. "six" adds the third-order invariants, which fix wx and wy for a region without
symmetry (a centrally symmetric region has vanishing odd moments and a singular matrix).
Their rows are small (r1, r2 are ratios of order 1e-3 that change by about their own size per
radian), which leaves L⁻¹ e of the square system unchanged but not the stop threshold's
meaning; and they are not one-to-one: the study's polygon has a twin pose, turned by
0.27 rad about the target, where all six features equal the desired ones
(`experiments/exercises/ex9c_moments.toml`).

Interaction matrix: Chaumette 2004's of the raw moments of a planar region on which
1/Z = A x + B y + C (`moment_interaction`, from moments of one order higher), carried to the
features by the chain rule (forward-mode derivatives: every quantity is a value and its 6 rates).
The tests check it against central differences of `measure`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.features.base import (
    FeatureType,
    Measurement,
    Observation,
    Stack,
    fronto_parallel_plane,
    plane_inverse_depth,
)
from vsexp.features.moments import wrap_half_turn
from vsexp.geometry.polygon import moment_index, raw_moments

if TYPE_CHECKING:
    from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]

SETS = {"six": ("x_n", "y_n", "a_n", "r1", "r2", "alpha"),
        "ellipse": ("x_n", "y_n", "a_n", "alpha"),
        "conic": ("E1", "E2", "E3", "E4", "E5")}
"""The feature sets of `region.features`, in the order of s (α, where present, last)."""
ORDER = 4
"""The raw moments kept by a measurement: the features use those to order 3, their interaction
matrix one order more."""
_INDEX = {pq: k for k, pq in enumerate(moment_index(ORDER))}


class Rate:
    """A batched value v (B,) with its rates g (B, 6) under the camera's twist: forward-mode
    derivatives through the features' arithmetic."""

    __slots__ = ("g", "v")

    def __init__(self, v: Array, g: Array):
        self.v, self.g = v, g

    def __add__(self, o):
        return Rate(self.v + o.v, self.g + o.g) if isinstance(o, Rate) else Rate(self.v + o, self.g)

    __radd__ = __add__

    def __neg__(self):
        return Rate(-self.v, -self.g)

    def __sub__(self, o):
        return self + (-o)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if isinstance(o, Rate):
            return Rate(self.v * o.v, self.g * o.v[:, None] + o.g * self.v[:, None])
        return Rate(self.v * o, self.g * o)

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, Rate):
            return Rate(self.v / o.v, (self.g * o.v[:, None] - o.g * self.v[:, None])
                        / (o.v * o.v)[:, None])
        return Rate(self.v / o, self.g / o)

    def __rtruediv__(self, o):
        return Rate(o / self.v, -o * self.g / (self.v * self.v)[:, None])

    def __pow__(self, n: int):
        return Rate(self.v ** n, n * self.v[:, None] ** (n - 1) * self.g)


def _sqrt(x):
    if isinstance(x, Rate):
        r = np.sqrt(x.v)
        return Rate(r, x.g / (2 * r)[:, None])
    return np.sqrt(x)


def _half_atan2(y, x):
    """½ atan2(y, x), with its rates for `Rate` arguments."""
    if isinstance(y, Rate):
        d = (x.v * x.v + y.v * y.v)[:, None]
        return Rate(0.5 * np.arctan2(y.v, x.v), 0.5 * (x.v[:, None] * y.g - y.v[:, None] * x.g) / d)
    return 0.5 * np.arctan2(y, x)


def moment_interaction(m: Array, plane: Array, order: int = ORDER - 1) -> Array:
    """L (B, K, 6) of the raw moments m_ij, i + j <= order (`moment_index`), of a planar region
    with raw moments m (B, >= K(order + 1)) on the plane 1/Z = A x + B y + C, plane (B, 3)
    (Chaumette 2004, Eq. 13), m_ij with a negative index being zero:

        m_vx = -i (A m_ij + B m_i-1,j+1 + C m_i-1,j) - A m_ij
        m_vy = -j (A m_i+1,j-1 + B m_ij + C m_i,j-1) - B m_ij
        m_vz = (i+j+3)(A m_i+1,j + B m_i,j+1 + C m_ij) - C m_ij
        m_wx = (i+j+3) m_i,j+1 + j m_i,j-1
        m_wy = -(i+j+3) m_i+1,j - i m_i-1,j
        m_wz = i m_i-1,j+1 - j m_i+1,j-1
    """
    A, Bp, C = plane[:, 0], plane[:, 1], plane[:, 2]
    zero = np.zeros(len(m))

    def M(i: int, j: int) -> Array:
        return zero if i < 0 or j < 0 else m[:, _INDEX[i, j]]

    pqs = moment_index(order)
    L = np.empty((len(m), len(pqs), 6))
    for k, (i, j) in enumerate(pqs):
        n = i + j + 3
        L[:, k, 0] = -i * (A * M(i, j) + Bp * M(i - 1, j + 1) + C * M(i - 1, j)) - A * M(i, j)
        L[:, k, 1] = -j * (A * M(i + 1, j - 1) + Bp * M(i, j) + C * M(i, j - 1)) - Bp * M(i, j)
        L[:, k, 2] = n * (A * M(i + 1, j) + Bp * M(i, j + 1) + C * M(i, j)) - C * M(i, j)
        L[:, k, 3] = n * M(i, j + 1) + j * M(i, j - 1)
        L[:, k, 4] = -n * M(i + 1, j) - i * M(i - 1, j)
        L[:, k, 5] = i * M(i - 1, j + 1) - j * M(i + 1, j - 1)
    return L


def _features(M: dict, scale, names: tuple[str, ...]) -> list:
    """The features `names` from the raw moments M {(p, q): value} to order 3 (arrays (B,), or
    `Rate`s for their rates too) and a_n's constant sqrt(A)."""
    a = M[0, 0]
    xg, yg = M[1, 0] / a, M[0, 1] / a
    mu20, mu11, mu02 = M[2, 0] - xg * M[1, 0], M[1, 1] - xg * M[0, 1], M[0, 2] - yg * M[0, 1]
    an = scale / _sqrt(a)
    out = {"x_n": an * xg, "y_n": an * yg, "a_n": an}
    if "alpha" in names:
        out["alpha"] = _half_atan2(2 * mu11, mu20 - mu02)
    if "E1" in names:  # Eq. 15.15's conic of the equivalent ellipse (`ellipse_of`)
        n20, n11, n02 = mu20 / a, mu11 / a, mu02 / a
        E1, E2 = n20 / n02, n11 / n02
        out.update(E1=E1, E2=E2, E3=-1 * xg + E2 * yg, E4=-1 * E1 * yg + E2 * xg,
                   E5=xg * xg + E1 * yg * yg - 2 * E2 * xg * yg
                   - 4 * (n20 * n02 - n11 * n11) / n02)
    if "r1" in names:
        mu30 = M[3, 0] - 3 * xg * M[2, 0] + 2 * xg * xg * M[1, 0]
        mu21 = M[2, 1] - 2 * xg * M[1, 1] - yg * M[2, 0] + 2 * xg * xg * M[0, 1]
        mu12 = M[1, 2] - 2 * yg * M[1, 1] - xg * M[0, 2] + 2 * yg * yg * M[1, 0]
        mu03 = M[0, 3] - 3 * yg * M[0, 2] + 2 * yg * yg * M[0, 1]
        a5 = a ** 5
        out["r1"] = ((mu30 - 3 * mu12) ** 2 + (3 * mu21 - mu03) ** 2) / a5
        out["r2"] = ((mu30 + mu12) ** 2 + (mu21 + mu03) ** 2) / a5
    return [out[n] for n in names]


def ellipse_of(m: Array) -> Array:
    """Eq. 15.15's E1..E5 (B, 5) of the equivalent ellipse of regions of raw moments m (B, K)
    (see the module docstring): the ellipse of the same area, centroid and inertia matrix."""
    M = {pq: m[:, _INDEX[pq]] for pq in moment_index(2)}
    a = M[0, 0]
    xg, yg = M[1, 0] / a, M[0, 1] / a
    n20, n11 = (M[2, 0] - xg * M[1, 0]) / a, (M[1, 1] - xg * M[0, 1]) / a
    n02 = (M[0, 2] - yg * M[0, 1]) / a
    E1, E2 = n20 / n02, n11 / n02
    det = n20 * n02 - n11 * n11
    return np.stack([E1, E2, -xg + E2 * yg, -E1 * yg + E2 * xg,
                     xg * xg + E1 * yg * yg - 2 * E2 * xg * yg - 4 * det / n02], axis=-1)


@dataclass
class RegionMeasurement(Measurement):
    """What `RegionFeature.measure` keeps: s (B, m), the raw moments behind it m (B, K) to
    `ORDER` (`geometry.polygon.moment_index`), and a_n's constant sqrt(A) (B,)."""

    m: Array
    scale: Array


class RegionFeature:
    """The moments of the polygon through the target points (see the module docstring):
    source "polygon", of its projected vertices (their noise: `noise.sigma` px on each); or
    "image", of its rendered region (`render.polygon`, at the true camera's resolution,
    `samples` × `samples` points a pixel; noise: `noise.sigma` grey levels on each pixel, of
    255 between outside and inside), formed by `formation` (`render.formation.Formation`;
    None: none), its moments those of the grey image or, with a `threshold` (grey levels), of
    the binary region above it."""

    uses_plane = True  # its depth information is the plane of the region, 1/Z = Ax + By + C

    def __init__(self, n_points: int, names: tuple[str, ...] = SETS["six"],
                 source: str = "polygon", samples: int = 4, tile: int = 16,
                 formation=None, threshold: float | None = None):
        self.n, self.names = n_points, tuple(names)
        self.size = len(self.names)
        self.source, self.samples, self.tile = source, samples, tile
        self.formation, self.threshold = formation, threshold
        self.uses_image = source == "image"  # it renders what the true camera sees

    def _rendered(self, obs: Observation, cam: CentralCamera) -> Array:
        """The raw moments (B, K) of the rendered region, in the controller's normalised
        coordinates (the camera model's intrinsics on the true camera's pixels)."""
        from vsexp.features.discs import GREY_LEVEL, _to_goal
        from vsexp.render.polygon import image_moments, render_polygon
        from vsexp.render.renderer import intrinsics

        c = obs.cam
        B = len(obs.uv)
        K = np.broadcast_to(intrinsics(c.fpix, c.u0, c.v0), (B, 3, 3))
        width, height = (int(np.max(np.asarray(x))) for x in (c.width, c.height))
        V = _to_goal(obs.P_c, obs.T_c_g)[..., :2]
        noise = None if obs.noise is None else obs.noise((height, width)) * GREY_LEVEL
        img = render_polygon(K, obs.T_c_g, V, width, height, self.samples, self.tile,
                             self.formation, noise)
        if self.threshold is not None:
            img = (img > self.threshold * GREY_LEVEL).astype(np.float64)
        return image_moments(img, ORDER, cam.fpix, cam.u0, cam.v0)

    def measure(self, obs: Observation, cam: CentralCamera) -> RegionMeasurement:
        """The moments of the projected polygon (or of its rendered region), in the
        controller's normalised coordinates; A from the target's own geometry (obs.P_c: the
        same in every frame)."""
        from vsexp.geometry.polygon import area

        if self.source == "image" and obs.T_c_g is not None:
            m = self._rendered(obs, cam)
        else:
            m = raw_moments(cam.normalized(obs.uv), ORDER)
        scale = np.sqrt(area(obs.P_c))
        M = {pq: m[:, _INDEX[pq]] for pq in moment_index(3)}
        return RegionMeasurement(np.stack(_features(M, scale, self.names), axis=-1), m, scale)

    def depth_true(self, obs: Observation) -> Array:
        if obs.plane_c is None:
            raise ValueError("region moments need a planar target")
        return plane_inverse_depth(obs.plane_c)

    def depth_constant(self, Z: Array) -> Array:
        return fronto_parallel_plane(Z)

    def interaction(self, meas: RegionMeasurement, depth: Array, cam: CentralCamera) -> Array:
        Lm = moment_interaction(meas.m, depth)
        M = {pq: Rate(meas.m[:, _INDEX[pq]], Lm[:, k]) for k, pq in enumerate(moment_index(3))}
        rows = _features(M, Rate(meas.scale, np.zeros((len(meas.scale), 6))), self.names)
        return np.stack([r.g for r in rows], axis=1)

    def error(self, s_star: Array, s: Array) -> Array:
        e = s_star - s
        if self.names[-1] == "alpha":
            e[:, -1] = wrap_half_turn(e[:, -1])
        return e


FEATURES_SETTING = Param(
    "region.features", "str", "six",
    "the region's moment features: 'six' (x_n, y_n, a_n, the third-order invariants r1, r2 and "
    "the orientation alpha: all six axes), 'ellipse' (the equivalent ellipse's x_n, y_n, a_n, "
    "alpha: vx, vy, vz, wz; servo it with controller.axes = [vx, vy, vz, wz]), 'conic' (Eq. "
    "15.15's E1..E5 of the equivalent ellipse, exercise 9c's ellipse servo)",
    choices=tuple(SETS), structural=True, extra={"unit": ""})


SOURCE = Param(
    "region.source", "str", "polygon",
    "what the region's moments are measured from: 'polygon', the projected vertices (Green's "
    "theorem, exact; noise.sigma in px on each vertex), or 'image', the region rendered at the "
    "camera's resolution and formed as the render.* settings say (noise.sigma in grey levels "
    "on each pixel)",
    choices=("polygon", "image"), structural=True, extra={"unit": ""})
SAMPLES = Param(
    "region.samples", "int", 4,
    "antialiasing of the rendered region: samples x samples points a pixel (1: binary)",
    minimum=1, maximum=16, structural=True, used_when={"region.source": ("image",)},
    extra={"unit": "per axis"})


THRESHOLD = Param(
    "region.threshold", "float", None,
    "grey level above which a pixel of the formed image is in the region (its moments those of "
    "that binary region: an illumination offset or gain cancels, blur rounds the corners, the "
    "antialiasing is lost); unset: the moments of the grey image itself (blur keeps its area "
    "and centroid, an illumination change scales or offsets its moments)", minimum=0,
    maximum=255, structural=True, used_when={"region.source": ("image",)},
    extra={"unit": "grey levels"})


def _formation(settings):
    """The image formation (`render.formation.Formation`) of resolved settings."""
    from vsexp.render.formation import Formation

    occluder = settings.get("render.occluder")
    return Formation(
        gain=settings.get("render.gain", 1.0), offset=settings.get("render.offset", 0.0),
        occluder=None if occluder is None else tuple(occluder),
        occluder_level=settings.get("render.occluder_level", 0.0),
        blur=settings.get("render.blur", 0.0), levels=settings.get("render.levels", "float"))


def _build(settings, n: int) -> Stack:
    threshold = settings.get("region.threshold")
    return Stack([RegionFeature(n, SETS[settings.get("region.features", "six")],
                                settings.get("region.source", "polygon"),
                                int(settings.get("region.samples", 4)),
                                formation=_formation(settings),
                                threshold=None if threshold is None or threshold != threshold
                                else float(threshold))])


def target_problem(P: Array) -> str | None:
    """Why target points P (N, 3) (goal frame) are not the vertices of a simple planar polygon
    in their order, or None."""
    from vsexp.geometry.polygon import is_simple

    P = np.asarray(P, dtype=float)
    centred = P - P.mean(axis=0)
    _, _, Vt = np.linalg.svd(centred)
    if len(P) >= 3 and is_simple(centred @ Vt[:2].T):
        return None
    return ("the polygon through the target points, in their order, crosses itself or has no "
            "area; expected the vertices of a simple polygon (moments_region)")


def polygon(n: int) -> Array:
    """The contract's target: a simple polygon of seven vertices without symmetry (n, 3),
    n >= 7 (more vertices on its last edge), in the goal's plane."""
    P = np.array([[-0.25, -0.2], [0.2, -0.25], [0.3, 0.1], [0.1, 0.05], [0.05, 0.3],
                  [-0.2, 0.2], [-0.1, 0.02]])
    extra = max(n, len(P)) - len(P)
    t = (np.arange(extra) + 1) / (extra + 1)
    P = np.concatenate([P, P[-1] + t[:, None] * (P[0] - P[-1])])
    return np.concatenate([P, np.zeros((len(P), 1))], axis=-1)


FEATURE = FeatureType(
    name="moments_region", rank=7, build=_build,
    settings=(FEATURES_SETTING, SOURCE, SAMPLES, THRESHOLD),
    min_points=(3, "a polygon has at least three vertices; without symmetry for r1, r2, alpha"),
    default_gain=0.08, default_eterm=1e-4, needs_plane=True,
    target=polygon, target_problem=target_problem,
    doc="image moments of the region bounded by the target polygon: centroid, normalised area, "
        "orientation and two third-order invariants (Chaumette 2004; exercise 9c)")
