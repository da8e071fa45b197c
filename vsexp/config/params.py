"""The engine's parameter table: every setting an experiment can fix or sweep.

One declaration serves four readers: `spec` validates a TOML file and `--set` overrides against
it, `sweep` knows which keys are structural (shared by a batch) and which may differ per episode,
`batch` fills in defaults before building engine arrays, and `spec.check_unused` refuses a setting
that no episode reads (`used_by`, `used_when`: read off `batch`, `servo` and `engine`). Keys are
dotted TOML paths.

Conventions a user must otherwise guess (also in `vsexp --help` and the README):

- A camera pose (`initial.pose`) is world-from-camera, T_w_c; `target.pose` is world-from-goal,
  T_w_g.
- `desired.pose` is not a camera pose: it is the goal seen from the desired camera, Cd_T_G, so
  the default SE3(0,0,1) puts the goal 1 m straight ahead. World-from-camera thinking
  (SE3(0,0,-1), "the camera 1 m behind the goal") puts the goal behind the camera.
- `controller.eterm` is in the units of the law's error: pixels for point IBVS (the norm of the
  measured, noisy, feature error over all 2N coordinates); for PBVS the norm of the
  remaining-motion twist log(C_T_G · Cd_T_G⁻¹), metres and radians in one 6-vector, not pixels;
  for lines, ellipses and intensities the norm of their own feature vectors.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from vsexp.common.setting import Param
from vsexp.control.arm_law import ARM_CHOICES, LIMITS, SPEED_LIMITS
from vsexp.control.frames import MAX_FRAMES
from vsexp.control.goal_motion import FEEDFORWARD, MOTIONS
from vsexp.control.law import AXES
from vsexp.control.loop import MAX_LATENCY
from vsexp.control.registry import AUTO, LAWS, implied_law, resolve
from vsexp.control.simulator import INSTALL as DIAGRAM_INSTALL
from vsexp.control.simulator import SIMULATORS
from vsexp.features.registry import FEATURES
from vsexp.render.settings import IMAGE_TYPES

# Value kinds: "float", "int", "str" (one of `choices`), "floats" (list of numbers),
# "pose" (an SE(3) written as in `vsexp.config.poses`), "points" (list of [x, y, z] or [u, v] rows),
# "depth" (the string "true", "estimate" or "filtered", a positive number, or one positive number
# a point),
# "gain" (a positive number or a list of six), "history" ("none", "full" or a positive int),
# "axes" (a list of distinct velocity components: `AXES` names, kept in twist order).

# the controller types: every registered feature type (`vsexp.features.registry`), and each law
# that takes no features (`vsexp.control.registry`: "pbvs", which implies that law) after the
# first
IBVS_TYPES: tuple[str, ...] = tuple(FEATURES)
_FEATURELESS = tuple(name for name, law in LAWS.items() if not law.features)
CONTROLLER_TYPES = (*IBVS_TYPES[:1], *_FEATURELESS, *IBVS_TYPES[1:])
SERVO_TYPES = CONTROLLER_TYPES  # every control law servoes
# the laws (`controller.law`): every registered law; "auto" (the default) is the law that
# controller.type implies (`control.registry.resolve`), so that every file written before
# there was a controller.law keeps its meaning and its spec hash
LAW_CHOICES = (AUTO, *LAWS)
# the laws with Jacobian policies, and the policies they offer (controller.jacobian's choices)
_POLICY_LAWS = tuple(name for name, law in LAWS.items() if law.jacobians)
JACOBIAN_CHOICES = tuple(dict.fromkeys(p for law in LAWS.values() for p in law.jacobians))
# Former controller types that are not control laws, and the [analysis] type that replaces each
# (`vsexp.analysis`): a file naming one gets one error saying so.
RETIRED_TYPES = {"flowfield": "flowfield"}
# the feature types that servo on the target points' pixels (desired.pstar, target.subset)
_IMAGE_POINT_TYPES = tuple(n for n, f in FEATURES.items() if f.image_points)
# the feature types whose depth may be estimated online (controller.depth0)
_ESTIMATE_TYPES = tuple(n for n, f in FEATURES.items()
                        if {"estimate", "filtered"} & set(f.depth_sources))
# target.subset (vsexp.config.subsets): which of the target's points point IBVS servoes on
SUBSET_MODES = ("all", "first", "random", "best")
MAX_BEST_SUBSETS = 5000  # subsets C(N, size) the 'best' search may visit
# controller.axes: the velocity components a law may command, in twist order (v, ω): AXES
# the laws that command a subset of the axes (the columns of their interaction matrix; PBVS
# its remaining-motion step's components)
_AXES_LAWS = ("ibvs", "lm", "pbvs", "rig")


def _p(*args, used_by: tuple[str, ...] = CONTROLLER_TYPES, **kwargs) -> Param:
    return Param(*args, used_by=used_by, **kwargs)


def _feature_rows() -> list[Param]:
    """The rows each feature type adds (`FeatureType.settings`), read by that type alone unless
    the row says otherwise."""
    return [p if p.used_by else replace(p, used_by=(name,))
            for name, f in FEATURES.items() for p in f.settings]


def _types_of(law) -> tuple[str, ...]:
    """The feature types a law that takes features servoes on (`LawType.takes`)."""
    return tuple(n for n in IBVS_TYPES if law.takes(n))


def _law_rows() -> list[Param]:
    """The rows each law adds (`LawType.settings`), read by that law alone (with every feature
    type it takes) unless the row says otherwise."""
    return [replace(p, used_by=p.used_by or (_types_of(law) if law.features else (name,)),
                    laws=p.laws or (name,))
            for name, law in LAWS.items() for p in law.settings]


_SERVO = {"used_by": SERVO_TYPES}  # read by every servoing law
# the laws with a feedforward of a moving goal's motion (`LawType.feedforward`)
_FEEDFORWARD_LAWS = tuple(name for name, law in LAWS.items() if law.feedforward)
_MOVING = {"goal.motion": MOTIONS[1:]}  # read only where the goal moves
_ARM = {"robot.arm": ARM_CHOICES[1:]}  # read only with an arm
# the laws an arm may carry: every law without a robot of its own (the pan/tilt head's motion)
# (and no law whose controlled frame is not the camera: a camera fixed in the world)
_ARM_LAWS = tuple(name for name, law in LAWS.items() if name != "pan_tilt" and law.frame is None)
_IBVS = {"used_by": IBVS_TYPES}

PARAMS: dict[str, Param] = {
    p.key: p
    for p in [
        # --- the true camera (what produces the measurements)
        _p("camera.f", "float", 8e-3, "focal length (m)", minimum=0, exclusive_minimum=True),
        _p("camera.rho", "float", 10e-6, "pixel pitch (m)", minimum=0, exclusive_minimum=True),
        _p("camera.width", "int", 1024, "image width (px)", minimum=1, maximum=65536),
        _p("camera.height", "int", 1024, "image height (px)", minimum=1, maximum=65536),
        _p("camera.u0", "float", None, "principal point u (px); default image centre"),
        _p("camera.v0", "float", None, "principal point v (px); default image centre"),
        # --- the controller's model of the camera (calibration error); None = the true value
        _p("model.f", "float", None, "controller's focal length (m)", minimum=0,
           exclusive_minimum=True, **_SERVO),
        _p("model.u0", "float", None, "controller's principal point u (px)", **_SERVO),
        _p("model.v0", "float", None, "controller's principal point v (px)", **_SERVO),
        # --- the goal object
        _p("target.type", "str", "grid", "goal geometry", choices=("grid", "circle", "points"),
           structural=True, **_SERVO),
        _p("target.n", "int", 2, "grid: n x n points; circle: n boundary points", minimum=1,
           maximum=1000, structural=True, **_SERVO, used_when={"target.type": ("grid", "circle")}),
        _p("target.side", "float", 0.5, "grid side length (m)", minimum=0,
           exclusive_minimum=True, **_SERVO, used_when={"target.type": ("grid",)}),
        _p("target.radius", "float", 0.5, "circle radius (m)", minimum=0, exclusive_minimum=True,
           **_SERVO, used_when={"target.type": ("circle",)}),
        _p("target.points", "points", None, "explicit points (N, 3) in the goal frame",
           structural=True, extra={"columns": 3}, **_SERVO,
           used_when={"target.type": ("points",)}),
        _p("target.pose", "pose", "SE3()", "pose of the goal in the world, world-from-goal T_w_g",
           **_SERVO),
        _p("target.subset", "str", "all",
           "the target points point IBVS servoes on: 'all', or target.subset_size of them, the "
           "'first' (in the target's order), a 'random' draw (from the episode's seed) or the "
           "'best': the subset whose stacked Jacobian at the desired view has the smallest "
           "condition number (searched over all subsets; exercise 4e). The point metrics "
           "(final_err_px) are measured on the chosen points",
           choices=SUBSET_MODES, structural=True, used_by=_IMAGE_POINT_TYPES,
           used_when={"desired.pstar": (None,)}),
        _p("target.subset_size", "int", 3,
           "points in the subset: at most the target's N, and for 'best' at most "
           f"{MAX_BEST_SUBSETS} subsets C(N, size)", minimum=3, maximum=1000, structural=True,
           used_by=_IMAGE_POINT_TYPES, used_when={"target.subset": SUBSET_MODES[1:],
                                         "desired.pstar": (None,)}),
        # --- the control law
        _p("controller.type", "str", "ibvs",
           "the feature type the law servoes on ('pbvs': position-based, no image features)",
           choices=CONTROLLER_TYPES, structural=True),
        _p("controller.gain", "gain", None,
           "gain lambda: a number or six diagonal values; default 0.08 (IBVS), 0.05 (PBVS)",
           **_SERVO),
        _p("controller.depth", "depth", "true",
           "depth for the Jacobian: 'true', a constant (or one a point), 'estimate' (Eq. 15.13 "
           "as printed), 'filtered' (its Kalman filter of 1/Z) or 'stereo' (triangulated by a "
           "camera rig: controller.law = 'rig')",
           used_by=IBVS_TYPES),
        _p("controller.depth0", "float", 1.0,
           "initial depth guess for 'estimate' and 'filtered' (m)",
           minimum=0, exclusive_minimum=True, used_by=_ESTIMATE_TYPES,
           used_when={"controller.depth": ("estimate", "filtered")}),
        _p("controller.jacobian", "str", "current", "where the interaction matrix is evaluated",
           choices=JACOBIAN_CHOICES, structural=True, **_IBVS, laws=_POLICY_LAWS),
        _p("controller.vmax", "float", float("inf"), "largest norm of the commanded velocity",
           minimum=0, exclusive_minimum=True, extra={"allow_inf": True}, **_SERVO),
        _p("controller.eterm", "float", None,
           "stop when the measured error norm (noise included) falls below this; default "
           "0.5 px (point IBVS: pixels), 1e-3 (PBVS: norm of the remaining-motion twist, m and "
           "rad, not pixels)", minimum=0, **_SERVO),
        _p("controller.niter", "int", 200, "largest number of steps", minimum=1,
           maximum=10_000_000, **_SERVO),
        _p("controller.motion", "str", "exp", "pose update: SE(3) exponential or first-order delta",
           choices=("exp", "delta"), structural=True, **_SERVO),
        _p("controller.fov", "str", "ignore",
           "a target point outside the image: 'ignore' computes on (even from step 0: vsexp "
           "plan counts such starts), 'fail' ends the episode as left_image",
           choices=("ignore", "fail"), structural=True, **_SERVO),
        _p("controller.cond_limit", "float", 1e8, "Jacobian condition number deemed singular",
           minimum=1, extra={"allow_inf": True}, **_IBVS),
        _p("controller.diverge_limit", "float", 1e3,
           "distance from the goal (m) beyond which an episode has diverged", minimum=0,
           exclusive_minimum=True, extra={"allow_inf": True}, **_SERVO),
        # controller.law after the rows older files list first (their messages list them)
        _p("controller.law", "str", AUTO,
           "the control law: " + ", ".join(f"'{n}'" for n in LAWS) + "; 'auto': the law "
           "controller.type implies (" + "".join(f"'{n}' for controller.type = '{n}', "
                                                 for n in _FEATURELESS)
           + f"else '{implied_law(IBVS_TYPES[0])}')",
           choices=LAW_CHOICES, structural=True),
        _p("controller.axes", "axes", list(AXES),
           "the velocity components the law commands (a list of distinct names of "
           + ", ".join(AXES) + ", kept in that order; at least one): it inverts only those "
           "columns of the interaction matrix and the others stay exactly zero (exercise 9b: "
           "five axes on an ellipse). Laws " + ", ".join(f"'{n}'" for n in _AXES_LAWS)
           + " (PBVS: its remaining-motion step on those components, moved by their "
           "exponential); the compiled point-IBVS steps serve all six alone",
           structural=True, used_by=(*IBVS_TYPES, "pbvs"), laws=_AXES_LAWS),
        # --- each law's own settings (`vsexp.control.registry`)
        *_law_rows(),
        # --- each feature type's own settings (photometric.*: `vsexp.features.photometric`)
        *_feature_rows(),
        # --- the sampled loop between the command and the camera's motion (`control.loop`;
        # their fit: `control.loop.loop_problem`)
        _p("loop.latency", "int", 0,
           "frames between the image and the velocity command: the command applied over step "
           "k was computed from the image of step k - latency (0: the same step)", minimum=0,
           maximum=MAX_LATENCY, **_SERVO),
        _p("loop.period", "float", None,
           "sample period, seconds per step: what the robot's dynamics (robot.tau, robot.wn) "
           "are discretised at (zero-order hold), and an arm's joint speeds (robot.arm) are "
           "measured and limited at; read only with them", minimum=0,
           exclusive_minimum=True, **_SERVO),
        _p("robot.tau", "float", None,
           "time constant of a first-order velocity-controlled robot (s); unset or 0: the "
           "robot follows its command at once", minimum=0, **_SERVO),
        _p("robot.wn", "float", None,
           "natural frequency of a second-order velocity-controlled robot (rad/s), with "
           "robot.zeta; unset or inf: it follows at once", minimum=0, exclusive_minimum=True,
           extra={"allow_inf": True}, **_SERVO),
        _p("robot.zeta", "float", None, "damping ratio of the second-order robot (robot.wn)",
           minimum=0, maximum=1000, **_SERVO),
        _p("loop.simulator", "str", "engine",
           "what runs the episodes: vsexp's batched 'engine', or 'bdsim': the loop as a bdsim "
           "block diagram (exercise 1b, `vsexp.control.diagram`; point IBVS and PBVS), one "
           f"episode at a time, the same numbers ({DIAGRAM_INSTALL})",
           choices=SIMULATORS, structural=True, **_SERVO),
        # --- a serial arm between the law and the camera (`control.arm_law`; its fit:
        # `control.arm_law.arm_problem`)
        _p("robot.arm", "str", "none",
           "the serial arm whose flange carries the camera: 'none' (a free-flying camera), "
           + ", ".join(f"'{a}'" for a in ARM_CHOICES[1:]) + ": the law's camera twist is "
           "resolved to joint rates by damped least squares and integrated in joint space "
           "(`vsexp.control.arm`)", choices=ARM_CHOICES, structural=True, laws=_ARM_LAWS,
           **_SERVO),
        _p("robot.q0", "floats", None,
           "the arm's joint angles at the start (rad, one per joint, within its limits); "
           "initial.pose is the camera's pose there, which places the arm's base. Unset: the "
           "base is placed so that the arm is at its nominal configuration at the desired "
           "camera pose, and the start's joints are solved by inverse kinematics from it (a "
           "start out of reach ends as 'unreachable')", laws=_ARM_LAWS, used_when=_ARM,
           **_SERVO),
        _p("robot.flange", "pose", None,
           "the camera's pose on the arm's flange, flange-from-camera (default: the flange "
           "frame itself)", laws=_ARM_LAWS, used_when=_ARM, **_SERVO),
        _p("robot.damping", "float", 0.0,
           "the damping lambda of the damped least squares q' = J^T (J J^T + lambda^2 I)^-1 v "
           "(0: the pseudo-inverse)", minimum=0, laws=_ARM_LAWS, used_when=_ARM,
           **_SERVO),
        _p("robot.limits", "str", "stop",
           "at the arm's joint limits: 'stop' ends the episode as joint_limit, 'clamp' holds "
           "the joints there", choices=LIMITS, laws=_ARM_LAWS, used_when=_ARM, **_SERVO),
        _p("robot.speed_limits", "str", "on",
           "the arm's joint speed limits (the model's qd_max, rad/s, at loop.period s per "
           "step, one second where unset): 'on' scales a step's whole joint-rate vector down "
           "where a joint would exceed its limit (its direction kept), 'off' ignores them",
           choices=SPEED_LIMITS, laws=_ARM_LAWS, used_when=_ARM, **_SERVO),
        # --- a moving goal and the feedforward of its motion (`control.goal_motion`; their
        # fit: `control.goal_motion.goal_problem`)
        _p("goal.motion", "str", "static",
           "how the target (and the desired camera pose with it) moves: 'static', 'twist' (a "
           "constant twist, goal.twist) or 'path' (a sinusoid per axis: goal.amplitude, "
           "goal.period, goal.phase); errors and metrics are relative to the moving goal",
           choices=MOTIONS, structural=True, **_SERVO),
        _p("goal.twist", "floats", None,
           "the target's constant twist (vx, vy, vz, wx, wy, wz) per step, in the world frame "
           "(the engine's velocity units: m/step, rad/step)", length=6, **_SERVO,
           used_when={"goal.motion": ("twist",)}),
        _p("goal.amplitude", "floats", None,
           "the path's amplitude along x, y, z (m): the target is displaced by "
           "a * (sin(2 pi k / period + phase) - sin(phase)) at step k", length=3, **_SERVO,
           used_when={"goal.motion": ("path",)}),
        _p("goal.period", "float", 100.0, "the path's period (steps)", minimum=0,
           exclusive_minimum=True, **_SERVO, used_when={"goal.motion": ("path",)}),
        _p("goal.phase", "floats", None,
           "the path's phase per axis (rad; default 0): (pi/2, 0, 0) with equal x and y "
           "amplitudes is a circle", length=3, **_SERVO, used_when={"goal.motion": ("path",)}),
        _p("goal.window", "int", 20,
           "the last poses of an episode (steps niter - window + 1 to niter) the tracking "
           "metrics (track_err_*) average over",
           minimum=1, maximum=10_000_000, **_SERVO, used_when=_MOVING),
        _p("controller.feedforward", "str", "none",
           "feedforward of the moving goal's motion added to the command: 'none', 'known' "
           "(its true twist in the camera frame) or 'estimated' (Corke and Good's predictor: "
           "measured by the law, alpha-beta filtered)", choices=FEEDFORWARD, structural=True,
           laws=_FEEDFORWARD_LAWS, used_when=_MOVING),
        _p("controller.ff_gain", "float", 0.5,
           "alpha of the estimated feedforward's alpha-beta filter (beta = alpha^2 / (2 - "
           "alpha)); 1 takes each measurement as it is", minimum=0, exclusive_minimum=True,
           maximum=1, laws=_FEEDFORWARD_LAWS,
           used_when={"controller.feedforward": ("estimated",), **_MOVING}),
        # --- start and goal
        _p("initial.pose", "pose", "SE3(1,1,-3)*SE3.Rz(0.6)",
           "initial camera pose, world-from-camera T_w_c", **_SERVO),
        _p("desired.pose", "pose", None,
           "the goal seen from the desired camera, Cd_T_G (not a world-from-camera pose); "
           "default SE3(0,0,1): the goal 1 m ahead", **_SERVO,
           used_when={"desired.pstar": (None,)}),
        _p("desired.pstar", "points", None,
           "desired image points (N, 2) in pixels, points IBVS only; instead of desired.pose",
           structural=True, extra={"columns": 2}, used_by=_IMAGE_POINT_TYPES),
        # --- measurement
        _p("noise.sigma", "float", 0.0,
           "Gaussian measurement noise standard deviation (px; for photometric features, grey "
           "levels of an 8-bit image)", minimum=0,
           **_SERVO),
        # --- what is kept
        _p("record.history", "history", "none", "per-step history: 'none', 'full' or every k-th",
           structural=True, **_SERVO),
        _p("record.frames", "int", 0,
           "most rendered frames kept per episode with its trace (the first, evenly spaced "
           "ones and the last: half of them or more; 8-bit PNG, at most 256 px a side); 0: "
           "none. Needs record.history",
           minimum=0, maximum=MAX_FRAMES, structural=True, used_by=IMAGE_TYPES),
    ]
}

NUMERIC_KINDS = ("float", "depth", "gain")
"""The kinds a continuous [sweep.random] distribution (uniform, normal, loguniform) may draw."""

STRUCTURAL_KEYS: tuple[str, ...] = tuple(k for k, p in PARAMS.items() if p.structural)

GROUP_LABEL_KEYS = ("target.type", "target.n", "target.points", "target.subset",
                    "target.subset_size", "controller.type", "controller.jacobian",
                    "controller.motion", "controller.fov", "photometric.grid",
                    "photometric.region", "photometric.sigma", "photometric.texture",
                    "desired.pstar", "record.history")
"""The structural keys whose values every stored group label holds, whatever they are (the
`group` column: a digest of a group's structural values, `sweep`; engine 7, before the laws
declared their own settings). A structural key added since (controller.law, a new law's or
feature type's own) enters a label only where it differs from its default, as
`spec.compute_hash` leaves out default base values: every stored experiment's groups keep
their labels, and a new type's structural setting changes none."""


def labelled(key: str, value: Any) -> bool:
    """Whether a structural key's (canonical) value enters its group's label."""
    from vsexp.config.keys import canonical

    return key in GROUP_LABEL_KEYS or value != canonical(key, PARAMS[key].default)



def default_gain(controller_type: str, law: str | None = AUTO) -> float:
    """The default gain of a (controller.type, controller.law): the law's own
    (`LawType.default_gain`), else the feature type's."""
    lt, ft = resolve(law, controller_type)
    return lt.default_gain if lt.default_gain is not None else ft.default_gain


def default_eterm(controller_type: str, law: str | None = AUTO) -> float:
    """The default stop threshold of a (controller.type, controller.law), as `default_gain`."""
    lt, ft = resolve(law, controller_type)
    return lt.default_eterm if lt.default_eterm is not None else ft.default_eterm


# the default gain and stop threshold of every controller type under the law it implies
DEFAULT_GAIN = {n: default_gain(n) for n in (*IBVS_TYPES, *_FEATURELESS)}
DEFAULT_ETERM = {n: default_eterm(n) for n in (*IBVS_TYPES, *_FEATURELESS)}


def defaults() -> dict[str, Any]:
    """Every key with its default value."""
    return {k: p.default for k, p in PARAMS.items()}


def reader(controller_type: str, law: str | None = AUTO) -> tuple[str, str]:
    """Who reads an episode's settings: (its law's name, its controller type as `used_by`
    names it: the feature type, or a law that takes no features by its own name)."""
    lt, ft = resolve(law, controller_type)
    return lt.name, (ft.name if ft is not None else lt.name)


def read_by(p: Param, controller_type: str, law: str | None = AUTO) -> bool:
    """Whether an episode of this controller type and law reads the setting `p` (its
    `used_by` and `laws`; not `used_when`)."""
    law_name, kind = reader(controller_type, law)
    return kind in p.used_by and (not p.laws or law_name in p.laws)


def reads(key: str, values: dict[str, Any]) -> bool:
    """Whether an episode with these parameter values reads `key` (its `used_by`, `laws`,
    `used_when`, `used_when_by`)."""
    p = PARAMS[key]
    own = p.used_when_by.get(values["controller.type"], {})
    return read_by(p, values["controller.type"], values.get("controller.law", AUTO)) and all(
        values[k] in admissible for k, admissible in (*p.used_when.items(), *own.items()))


# What `[sweep.random] key = { perturb = POSE, translation = t, rotation = r }` draws, as `vsexp
# plan` and `vsexp --help` say it (the code is `vsexp.config.sweep.draws._draw`).
PERTURB_DOC = ("perturb: the pose's origin moves by an offset uniform in the ball of radius "
               "translation (m, world frame); the pose then turns about its own origin by an "
               "angle uniform in [0, rotation] (rad) about an axis uniform on the sphere")


# The unit of every key's value ("" where it has none), as `vsexp keys` and the README's table
# show it: tests/test_keys.py requires an entry for every key, so a key added above needs one.
UNITS: dict[str, str] = {
    "camera.f": "m", "camera.rho": "m", "camera.width": "px", "camera.height": "px",
    "camera.u0": "px", "camera.v0": "px", "model.f": "m", "model.u0": "px", "model.v0": "px",
    "target.type": "", "target.n": "points", "target.side": "m", "target.radius": "m",
    "target.points": "m", "target.pose": "m, rad", "target.subset": "",
    "target.subset_size": "points", "controller.law": "", "controller.type": "",
    "controller.gain": "1/step",
    "controller.depth": "m", "controller.depth0": "m", "controller.depth_prior": "1/m",
    "controller.depth_process": "1/m per step", "controller.depth_pixel": "px",
    "controller.jacobian": "", "controller.axes": "",
    "controller.vmax": "m/step, rad/step", "controller.eterm": "the law's error (px: point IBVS)",
    "controller.niter": "steps", "controller.motion": "", "controller.fov": "",
    "controller.cond_limit": "", "controller.diverge_limit": "m",
    "photometric.grid": "samples", "photometric.region": "of the image side",
    "photometric.sigma": "grid samples", "photometric.texture": "",
    "initial.pose": "m, rad", "desired.pose": "m, rad", "desired.pstar": "px",
    "noise.sigma": "px (photometric: grey levels)", "record.history": "steps",
    "record.frames": "frames",
    "loop.latency": "frames", "loop.period": "s/step", "robot.tau": "s", "robot.wn": "rad/s",
    "robot.zeta": "", "loop.simulator": "", "goal.motion": "", "goal.twist": "m/step, rad/step",
    "goal.amplitude": "m", "goal.period": "steps", "goal.phase": "rad", "goal.window": "steps",
    "controller.feedforward": "", "controller.ff_gain": "",
    "robot.arm": "", "robot.q0": "rad", "robot.flange": "m, rad", "robot.damping": "",
    "robot.limits": "", "robot.speed_limits": "",
    # a law's or feature type's own rows give theirs as extra["unit"]
    **{p.key: p.extra["unit"] for kind in (*LAWS.values(), *FEATURES.values())
       for p in kind.settings if "unit" in p.extra},
}
