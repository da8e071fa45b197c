"""Points found by image processing (Sect. 15.2 on a rendered image): s is the pixel coordinates
of dark discs' centroids, extracted from the rendered camera image (`render.discs`: discs of
radius `discs.radius` on the target's points, on a light plane, formed as every rendered image)
and matched to the model points (`render.blobs`: threshold, connected components, weighted
centroids, an assignment within `discs.gate` pixels of each predicted position).

The prediction is the feature's own previous measurement (`Observation.prior`, which the IBVS
law hands it), or at the first step (and at the goal) the true projections of the points. Its
interaction matrix is the point Jacobian (Eq. 15.6) at the extracted points with each model
point's depth: the centroid of a disc's image is not the image of its centre under
perspective (a bias of order r²/Z² times the plane's tilt), which the contract's tolerance
holds (`fd_tolerance`).

A disc lost (left the image, cut by the border, merged with another, occluded, or without a blob
within the gate) is NaN in s: its error and rows of L are zero, and it stays lost. With
`discs.lost = "end"` the episode ends with the status `lost_feature` at the step a disc is lost;
with "drop" it goes on without it while at least `MIN_POINTS` discs remain. A disc missing
from the desired view (s*) is judged the same way, at the first step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.features.base import FeatureType, Measurement, Observation, Stack
from vsexp.features.points import PointFeature

if TYPE_CHECKING:
    from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]

GREY_LEVEL = 1.0 / 255.0
LOST_MODES = ("end", "drop")
MIN_POINTS = 3
"""Fewest discs the law goes on with under `discs.lost = "drop"` (three points fix the pose)."""


@dataclass
class DiscMeasurement(Measurement):
    """The extracted points s (B, 2N) (NaN where lost), whether the episode has lost what
    it cannot go on without (B,): the status `lost_feature`, and the rendered images they were
    extracted from (B, H, W) (`record.frames` keeps some)."""

    lost: NDArray | None = None
    image: Array | None = None


class DiscFeature(PointFeature):
    """s = (u1, v1, ...) of the n discs' extracted centroids in the camera's pixels, from an image
    rendered at `width` × `height`; `centres` (B, N, 2): the discs' goal-frame (X, Y), set by
    the feature type's parameters (they are the episodes' target points)."""

    uses_image = True

    def __init__(self, n_points: int, radius: float, threshold: float | None, gate: float,
                 lost: str, width: int, height: int, formation, tile: int = 16,
                 keep_image: bool = False):
        super().__init__(n_points)
        self.radius, self.threshold, self.gate, self.lost = radius, threshold, gate, lost
        self.width, self.height, self.formation, self.tile = width, height, formation, tile
        self.keep_image = keep_image  # the measurement keeps its images (`record.frames`)
        self._goal_lost: NDArray | None = None  # (B, 2N): the discs the last s* lacked

    def _scale(self, cam: CentralCamera, B: int) -> tuple[Array, Array]:
        def col(x):
            return np.broadcast_to(np.asarray(x, float).reshape(-1), (B,))

        return self.width / col(cam.width), self.height / col(cam.height)

    def measure(self, obs: Observation, cam: CentralCamera) -> DiscMeasurement:
        """Render what the true camera sees, extract and match (noise: grey levels a pixel)."""
        from vsexp.render.blobs import extract, ring_of
        from vsexp.render.discs import render_discs
        from vsexp.render.renderer import intrinsics, scaled_intrinsics

        B, N = obs.uv.shape[:2]
        c = obs.cam
        K = scaled_intrinsics(intrinsics(c.fpix, c.u0, c.v0), c.width, c.height, self.width,
                              self.height)
        K = np.broadcast_to(K, (B, 3, 3)) if len(K) == 1 else K
        T_c_g = obs.T_c_g
        # the disc centres: the target points in the goal's frame, from the camera's view
        P_g = _to_goal(obs.P_c, T_c_g)
        noise = None
        if obs.noise is not None:
            noise = obs.noise((self.height, self.width)) * GREY_LEVEL
        img = render_discs(K, T_c_g, P_g[..., :2], self.radius, self.width, self.height,
                           self.formation, noise, self.tile)
        su, sv = self._scale(c, B)
        prior = obs.prior
        pred = obs.uv if prior is None else prior.s.reshape(B, N, 2)
        scale = np.stack([su, sv], axis=-1)[:, None]
        found = extract(img, (pred + 0.5) * scale - 0.5, self.threshold, self.gate,
                        ring_of(self.formation.blur))
        uv = (found + 0.5) / scale - 0.5
        missing = np.isnan(uv).any(axis=-1)
        uv[missing] = np.nan
        n_lost = missing.sum(axis=1)
        lost = n_lost > 0 if self.lost == "end" else N - n_lost < min(MIN_POINTS, N)
        return DiscMeasurement(uv.reshape(B, -1), lost, img if self.keep_image else None)

    def interaction(self, meas: Measurement, depth: Array, cam: CentralCamera) -> Array:
        """L, its rows zero for a disc lost in s, or absent from the s* of the last `error`
        (on the same episodes: the laws form the error first, then L)."""
        L = super().interaction(meas, depth, cam)
        bad = np.isnan(meas.s)
        if self._goal_lost is not None and self._goal_lost.shape == bad.shape:
            bad = bad | self._goal_lost
        if bad.any():
            L = np.where(bad[..., None], 0.0, L)
        return L

    def error(self, s_star: Array, s: Array) -> Array:
        """s* − s, zero for a disc lost in either. Which discs s* lacks is kept for
        `interaction`, so that such a disc is dropped from the current view too: its zero error
        with its rows of L kept would have the law hold it still in the image."""
        self._goal_lost = np.isnan(s_star)
        e = s_star - s
        return np.where(np.isnan(e), 0.0, e)


def _to_goal(P_c: Array, T_c_g: Array) -> Array:
    """Camera-frame points (B, N, 3) in the goal's frame, through T_c_g (B, 4, 4)."""
    return (P_c - T_c_g[:, None, :3, 3]) @ T_c_g[:, :3, :3]


def lost_of(meas: Measurement | None) -> NDArray | None:
    """Which episodes a measurement (a stack's, or one feature's) says have lost a disc
    (`DiscMeasurement.lost`), None where no part can lose one (or no measurement)."""
    if meas is None:
        return None
    parts = getattr(meas, "parts", None) or (meas,)
    flags = [p.lost for p in parts if getattr(p, "lost", None) is not None]
    return None if not flags else np.logical_or.reduce(flags)


_TYPE = "ibvs_discs"
SETTINGS = (
    Param("discs.radius", "float", 0.03, "radius of the target's dark discs on its plane",
          minimum=0, exclusive_minimum=True, maximum=100, structural=True,
          extra={"unit": "m"}),
    Param("discs.threshold", "float", 0.5,
          "intensity below which a pixel is a disc's (the plane is 0.8, a disc 0.2); 0: "
          "Otsu's threshold of each image", minimum=0, maximum=1, structural=True,
          extra={"unit": ""}),
    Param("discs.gate", "float", 20.0,
          "largest distance of a matched blob from its predicted position (rendered pixels); "
          "keep it below the discs' spacing", minimum=0, exclusive_minimum=True,
          maximum=1e6, structural=True, extra={"unit": "px"}),
    Param("discs.lost", "str", "end",
          "a lost disc (left, cut, merged, occluded, unmatched): 'end' the episode "
          "(lost_feature); 'drop' it and go on while three remain", choices=LOST_MODES,
          structural=True, extra={"unit": ""}),
)


def _build(settings, n: int) -> Stack:
    from vsexp.features.luminance import render_size
    from vsexp.render.formation import Formation

    occluder = settings["render.occluder"]
    threshold = settings["discs.threshold"]
    formation = Formation(
        gain=settings["render.gain"], offset=settings["render.offset"],
        occluder=None if occluder is None else tuple(occluder),
        occluder_level=settings["render.occluder_level"], blur=settings["render.blur"],
        levels=settings["render.levels"])
    width, height = render_size(settings)
    return Stack([DiscFeature(
        n, settings["discs.radius"], None if not threshold > 0 else float(threshold),
        settings["discs.gate"], settings["discs.lost"], width, height,
        formation, settings["render.tile"], keep_image=bool(settings.get("record.frames")))])


def _params(setup):
    for key in ("width", "height"):
        if setup.settings[f"render.{key}"] is None and \
                setup.table[f"camera.{key}"].nunique() > 1:
            raise ValueError(f"camera.{key}: differs between the episodes of one batch; set "
                             f"render.{key}, the rendered image's, for all of them")
    from vsexp.features.points import point_params

    return point_params(setup)


FEATURE = FeatureType(
    name=_TYPE, rank=8, build=_build, settings=SETTINGS,
    min_points=(3, "three points fix the pose"),
    default_gain=0.08, default_eterm=0.5, needs_plane=True,
    # the centroid of a disc's image is not its centre's image (perspective): L against the
    # central differences of its own measurement, measured 0.76 % at the contract's near starts
    # (256 x 256 rendered, discs of 0.03 m: 5 px radius; 0.47 % at 512 x 512)
    fd_tolerance=0.02,
    contract_settings={"render.width": 256, "render.height": 256},
    doc="the centroids of dark discs extracted from the rendered image, matched to the target "
        "points (threshold, connected components, assignment within a gate)",
    params=_params)
