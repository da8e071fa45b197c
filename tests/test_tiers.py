"""Interpreted or compiled, a kernel gives the same bits (`vsexp.geometry.jit`), so the choice
between them, made by the size of each call, never changes an episode's results.

Kernel by kernel on random numbers with NaN, infinities, zeros, signed zeros and extreme
magnitudes mixed in; then whole episodes of every law through the engine (the fused point-IBVS
steps and the generic step, with noise, first-order motion, the speed limit, the field-of-view
rule and every depth source), once with every kernel interpreted and once compiled. And which
one runs: a small run compiles nothing; a call that pays compiles, says so on stderr and is
cached; the fork server loads what the cache holds and compiles nothing."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from runner_helpers import ROOT, cli_env
from test_fused import CASES, START, _poses, cam

from vsexp.control import ekf_kernels, fused, lm_kernels, metric_kernels, pose_kernels  # noqa: F401
from vsexp.control.engine import simulate
from vsexp.control.law import compiled_stepper
from vsexp.geometry import jacobi, jit, kernels, se3  # noqa: F401
from vsexp.run.servo import IBVS, PBVS, IBVSEllipse, IBVSLines

SPECIAL = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300, -1e300, 1e-300, 5e-324])


def _floats(rng: np.random.Generator, shape: tuple, scale: float = 1.0,
            special: float = 0.05) -> np.ndarray:
    """Normal numbers of `scale`, with a share `special` of SPECIAL values mixed in."""
    x = rng.normal(scale=scale, size=shape)
    mask = rng.random(shape) < special
    x[mask] = rng.choice(SPECIAL, size=int(mask.sum()))
    return x


def _poses_of(rng: np.random.Generator, B: int) -> np.ndarray:
    """Rigid poses (B, 4, 4), a few with special numbers in them."""
    T = se3.trans(0, 0, -3) @ se3.exp(rng.normal(scale=[0.3, 0.3, 0.3, 0.5, 0.5, 2.0],
                                                 size=(B, 6)))
    for b in rng.choice(B, size=3, replace=False):
        T[b, rng.integers(3), rng.integers(4)] = rng.choice(SPECIAL)
    return np.ascontiguousarray(T)


def _arguments(name: str, rng: np.random.Generator, B: int = 37) -> tuple:
    """Arguments for kernel `name`, outputs as fresh arrays (filled with a marker)."""
    N, f = 5, _floats
    out = lambda *shape: np.full(shape, 7.25)  # noqa: E731
    cam_ = (np.abs(f(rng, (B,), 800)) + 1, f(rng, (B,), 500), f(rng, (B,), 500))
    if name == "kernels.cross_sums":
        return f(rng, (4, 6, B)), f(rng, (3, 6, B)), out(4, 3, B)
    if name == "kernels.solve_normal":
        C = f(rng, (6, 8, B), special=0.01)
        C[:, :, 0] = 0.0  # a singular system
        return C, f(rng, (2, 8, B)), True, out(6, 2, B), out(B)
    if name == "kernels.view_points":
        return (_poses_of(rng, B), f(rng, (B, N, 3)), *cam_, np.full(B, 1024.0),
                np.full(B, 1024.0), out(B, N, 3), out(B, N, 2), out(B), np.zeros(B, bool))
    if name == "kernels.point_jacobian":
        return f(rng, (B, N, 2), 300), f(rng, (B, N)), *cam_, out(6, N, 2, B)
    if name == "kernels.compose_exp":
        twist = f(rng, (B, 6))
        twist[:5, 3:] *= 1e-5  # the series below SMALL_ANGLE
        return _poses_of(rng, B), twist, out(B, 4, 4)
    if name == "kernels.rpy_matrices":
        return f(rng, (B, 3), 3.0), out(B, 3, 3)
    if name == "jacobi.singular_values":
        return f(rng, (6, 8, B), special=0.01), out(B, 6)
    if name == "metric_kernels.image_path_step":
        return (f(rng, (B, N, 2), 300), f(rng, (B, N, 2), 300), f(rng, (B, N, 2), 300),
                f(rng, (B, N, 2), 300), np.abs(f(rng, (B,), 1e4)), *cam_[1:], f(rng, (B,)),
                f(rng, (B,)), f(rng, (B,)))
    if name == "metric_kernels.jitter_step":
        return (f(rng, (B, 6)), f(rng, (B, 6)), rng.random(B) < 0.7,
                rng.integers(0, 3, B).astype(float), f(rng, (B,)), f(rng, (B,)))
    if name == "pose_kernels.refine_poses":
        P = rng.normal(scale=0.3, size=(B, N, 3))
        uv = f(rng, (B, N, 2), 300) + 500
        return _poses_of(rng, B), P, uv, *cam_, 3, out(B, 4, 4), out(B)
    if name == "pose_kernels.fractional_moves":
        return (_poses_of(rng, B), _poses_of(rng, B), np.abs(f(rng, (B,))), out(B, 4, 4),
                out(B, 6), out(B, 6))
    if name == "pose_kernels.carry":
        return _poses_of(rng, B), _poses_of(rng, B), out(B, 4, 4)
    if name in ("ekf_kernels.update_all", "ekf_kernels.predict_all"):
        x = f(rng, (B, 12), 0.5)
        x[:5, 3:6] *= 1e-5  # the series below SMALL_ANGLE
        A = rng.normal(size=(B, 12, 12))
        P = np.ascontiguousarray(A @ np.swapaxes(A, -1, -2) * 1e-4)
        if name == "ekf_kernels.predict_all":
            return x, P, _poses_of(rng, B), np.abs(f(rng, (B, 12), 1e-4)), out(B, 4, 4)
        return (x, P, f(rng, (B, 2 * N), 300) + 500, rng.normal(scale=0.3, size=(B, N, 3)),
                *cam_, np.abs(f(rng, (B,))), out(B, 4, 4))
    if name == "arm_kernels.arm_step":
        from vsexp.geometry.arm_models import PANDA

        q = PANDA.qn + rng.normal(scale=0.3, size=(B, 7))
        q[:3] = [[np.nan] * 7, [np.inf] * 7, PANDA.qn]  # special joints, and one at its qn
        q[2, 4] = 0.0
        T_f_c = np.ascontiguousarray(se3.trans(0, 0, 0.05)[None].repeat(B, axis=0))
        nu = f(rng, (B, 6), 0.05)
        dq_max = np.where(rng.random((B, 7)) < 0.5, np.inf, 0.01)
        damping = np.abs(f(rng, (B,), 0.05))
        damping[rng.random(B) < 0.5] = 0.0  # undamped: a Runge-Kutta step and a Newton one
        return (PANDA.links, PANDA.offset, q, T_f_c, nu, damping, dq_max,
                PANDA.qlim[0].copy(), PANDA.qlim[1].copy(), rng.random(B) < 0.5, 2,
                out(B, 7), np.zeros(B, bool), out(B, 6, 7), out(B), out(B, 2), out(B, 4, 4))
    if name == "arm_kernels.camera_chain":  # the episode axis last
        from vsexp.geometry.arm_models import PANDA

        q = np.ascontiguousarray((PANDA.qn + f(rng, (B, 7), 0.3)).T)
        T_f_c = np.ascontiguousarray(_poses_of(rng, B).transpose(1, 2, 0))
        return (PANDA.links, PANDA.offset, q, T_f_c, out(4, 4, B), out(6, 7, B),
                bool(rng.integers(2)))
    if name == "warp.warp":
        Hinv = np.ascontiguousarray(np.linalg.inv(_homographies(rng, B)))
        top, left = (int(x) for x in rng.integers(0, 4, size=2))
        return (rng.random((20, 30)), Hinv, bool(rng.integers(2)), 0.5, top, left,
                out(B, 12, 16))
    if name == "formation.saturate":  # around [0, 1], ties of the 8-bit rounding among them
        x = np.concatenate([f(rng, (B * 8,)) * 0.7 + 0.5, np.arange(-2, 258) / 255.0,
                            (np.arange(0, 255) + 0.5) / 255.0])
        return x, bool(rng.integers(2))
    if name == "lm_kernels.operator_product":  # a long sum (pairwise) and a short one,
        m = int(rng.choice([7, 300]))  # of episodes sharing operators (one unused)
        return f(rng, (4, 6, m)), rng.integers(0, 3, B), f(rng, (B, m)), out(B, 6)
    if name == "pairwise.row_sum_squares":  # a long sum (pairwise) and a leaf's
        return f(rng, (B, int(rng.choice([9, 300, 1000])))), out(B)
    if name == "discs.disc_image":
        Hinv = np.ascontiguousarray(np.linalg.inv(_homographies(rng, B)))
        C = rng.normal(scale=0.1, size=(B, 4, 2))
        return Hinv, C, 0.03, abs(rng.normal()) + 0.3, 0.9, 0.1, out(B, 12, 16)
    if name == "polygon.polygon_image":
        Hinv = np.ascontiguousarray(np.linalg.inv(_homographies(rng, B)))
        return Hinv, rng.normal(scale=0.1, size=(B, 5, 2)), 2, out(B, 12, 16)
    raise KeyError(name)


def _homographies(rng: np.random.Generator, B: int) -> np.ndarray:
    """Plane-to-pixel homographies (B, 3, 3) of cameras at random poses (`_poses_of`'s, some
    seeing the plane from behind, a few with special numbers in them)."""
    T = _poses_of(rng, B)
    H = np.stack([T[:, :3, 0], T[:, :3, 1], T[:, :3, 3]], axis=-1)
    H[:, :2] *= 800.0
    H[:, :2] += 8.0 * H[:, 2:]
    return H


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """The same numbers: equal values, NaN where NaN, and the same sign of every zero and
    infinity (a NaN's sign bit is not a value: numpy's own operations do not keep it)."""
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    number = ~np.isnan(a)
    return np.array_equal(a, b, equal_nan=True) and bool(
        (np.signbit(a[number]) == np.signbit(b[number])).all())


def _import_every_kernel_module() -> None:
    """Import every package module that imports numba (`jit.kernel_sources`' rule), so that
    `jit.KERNELS` holds every kernel whatever the other test files happened to import first."""
    root = Path(jit.__file__).resolve().parents[1]
    for path in jit.kernel_sources(str(root)):
        parts = Path(path).resolve().relative_to(root.parent).with_suffix("").parts
        importlib.import_module(".".join(parts[:-1] if parts[-1] == "__init__" else parts))


_import_every_kernel_module()
BY_NAME = {k.name: k for k in jit.KERNELS}


@pytest.mark.parametrize("name", sorted(set(BY_NAME) - {"fused.point_ibvs_steps",
                                                      "fused.point_ibvs_steps_few",
                                                      "fused_arm.arm_ibvs_steps"}))
def test_each_kernel_interpreted_gives_its_compiled_bits(name):
    k = BY_NAME[name]
    for seed in range(3):
        args = _arguments(name, np.random.default_rng(seed))
        copies = [tuple(np.copy(a) if isinstance(a, np.ndarray) else a for a in args)
                  for _ in range(2)]
        with jit.forced("python"):
            k(*copies[0])
        with jit.forced("compiled"):
            k(*copies[1])
        for i, (p, c) in enumerate(zip(*copies, strict=True)):
            if isinstance(p, np.ndarray):
                assert _same_bits(p, c), (name, seed, i)


SERVOS = [*(f"points_{case}" for case in CASES), "points_lanes", "points_history", "pbvs",
          "pbvs_delta", "ekf_pbvs", "lines", "ellipse", "panda"]


def _servo(case: str):
    """Episodes of every law: point IBVS in every case of the fused steps' contract (summary
    only: the fused steps, on fewer lanes than `LANES` and on all of them), with a history
    (the generic step), PBVS, lines, an ellipse."""
    B = 24
    if case.startswith("points_") and case not in ("points_history", "points_lanes"):
        return IBVS(cam, pose0=_poses(B), seed=np.arange(B, dtype=np.uint64), record="none",
                    **CASES[case.removeprefix("points_")])
    if case == "points_lanes":  # more episodes than lanes: the constant-width kernel
        B = fused.LANES + 5
        return IBVS(cam, pose0=_poses(B, seed=2), seed=np.arange(B, dtype=np.uint64),
                    record="none", noise=0.4, depth="estimate", jacobian="mean", vmax=0.08)
    if case == "points_history":
        return IBVS(cam, pose0=_poses(B), seed=np.arange(B, dtype=np.uint64), noise=0.4,
                    depth="estimate", record=3)
    poses = START @ se3.exp(np.random.default_rng(1).normal(scale=0.1, size=(8, 6)))
    if case == "panda":  # the arm's fused steps (`control.fused_arm`), damped and clamped too
        return IBVS(cam, pose0=se3.trans(0, 0, -1) @ se3.exp(np.random.default_rng(1).normal(
            scale=0.08, size=(4, 6))), seed=np.arange(4, dtype=np.uint64), record="none",
            noise=0.3, niter=30, settings={"robot.arm": "panda",
                                           "robot.damping": [0.0, 0.0, 0.05, 0.0],
                                           "robot.limits": ["stop", "clamp", "stop", "stop"]})
    if case.startswith("pbvs") or case == "ekf_pbvs":
        return PBVS(cam, pose0=poses, seed=np.arange(8, dtype=np.uint64), noise=0.3,
                    motion="delta" if case == "pbvs_delta" else "exp",
                    settings={"controller.law": "pbvs" if case != "ekf_pbvs" else case})
    near = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4) @ se3.exp(
        np.random.default_rng(1).normal(scale=0.05, size=(4, 6)))
    if case == "lines":
        return IBVSLines(cam, pose0=near, seed=np.arange(4, dtype=np.uint64), noise=0.2)
    return IBVSEllipse(cam, pose0=near)


@pytest.mark.parametrize("case", SERVOS)
def test_whole_episodes_interpreted_give_their_compiled_bits(case):
    servo = _servo(case)
    results = {}
    for how in ("python", "compiled"):
        with jit.forced(how):
            results[how] = simulate(servo.law, servo.episodes, servo.options)
    py, comp = results["python"], results["compiled"]
    np.testing.assert_array_equal(py.status, comp.status)
    np.testing.assert_array_equal(py.steps, comp.steps)
    for name in comp.metrics:
        assert _same_bits(np.asarray(py.metrics[name]), np.asarray(comp.metrics[name])), name
    assert _same_bits(py.pose, comp.pose)
    if case == "panda":
        assert compiled_stepper(servo.law, servo.episodes, servo.options) is not None
    if case.startswith("points_") and case != "points_history":
        assert compiled_stepper(servo.law, servo.episodes, servo.options) is not None
        generic = replace(servo.options, fused=False)
        with jit.forced("python"):
            a = simulate(servo.law, servo.episodes, generic)
        with jit.forced("compiled"):
            b = simulate(servo.law, servo.episodes, generic)
        for name in b.metrics:
            assert _same_bits(np.asarray(a.metrics[name]), np.asarray(b.metrics[name])), name


# --- which one runs, in fresh processes and an empty cache ---------------------------------------

WHICH = """
import json, sys
import numpy as np
from vsexp.geometry import jit, kernels
from vsexp.control import fused, metric_kernels, pose_kernels
from vsexp.geometry import jacobi
small = np.tile(np.eye(4), (3, 1, 1))
kernels.compose_exp(small, np.zeros((3, 6)), np.empty((3, 4, 4)))
after_small = [k.name for k in jit.KERNELS if k.signatures]
B = int(sys.argv[1])
T = np.tile(np.eye(4), (B, 1, 1))
out = np.empty((B, 4, 4))
kernels.compose_exp(T, np.full((B, 6), 0.01), out)
print(json.dumps({"after_small": after_small,
                  "compiled": [k.name for k in jit.KERNELS if k.signatures],
                  "right": bool(np.isfinite(out).all())}))
"""


def test_a_call_that_pays_compiles_once_says_so_and_is_cached(tmp_path):
    env = cli_env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    runs = [subprocess.run([sys.executable, "-c", WHICH, "200000"], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=600) for _ in range(2)]
    for out in runs:
        assert out.returncode == 0, out.stderr
    first, second = (json.loads(o.stdout) for o in runs)
    assert first == second == {"after_small": [], "compiled": ["kernels.compose_exp"],
                               "right": True}
    # said once, at once, naming the kernel, about how long, and where it is cached
    assert runs[0].stderr.splitlines() == [
        f"vsexp: compiling kernels.compose_exp for this machine (once, about 1 s; cached in "
        f"{tmp_path / 'numba'})"], runs[0].stderr
    assert runs[1].stderr == ""  # loaded from the cache: nothing to say
    assert list((tmp_path / "numba").rglob("kernels.compose_exp-*.nbi"))


def test_a_small_first_run_compiles_nothing(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('name = "s"\n[controller]\ntype = "ibvs"\n[noise]\nsigma = 0.2\n'
                    '[sweep.grid]\n"controller.depth" = ["true", 1.0]\n[sweep]\nrepeats = 3\n')
    code = ("import sys, json; from vsexp.cli import main\n"
            "try:\n    main(sys.argv[1:], standalone_mode=False)\n"
            "except SystemExit as e:\n    assert not e.code\n"
            "from vsexp.geometry import jit\n"
            "print(json.dumps([k.name for k in jit.KERNELS if k.signatures]))")
    out = subprocess.run([sys.executable, "-c", code, "run", str(toml), "--results",
                          str(tmp_path / "r")], env=cli_env(NUMBA_CACHE_DIR=str(tmp_path / "n")),
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == []
    assert "compiling" not in out.stderr and "6/6 episodes" in out.stderr
    assert not list((tmp_path / "n").rglob("*.nb[ic]"))


SERVER = """
import json, sys
import numpy as np
from vsexp.control import pose_kernels
from vsexp.geometry import jit
with jit.forced("compiled"):
    pose_kernels.carry(np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (2, 1, 1)),
                  np.empty((2, 4, 4)))
from vsexp.run.pool import SupervisedPool
from test_tiers import compiled_in_this_process
with SupervisedPool(1, compiled_in_this_process) as pool:
    [(_, got)] = list(pool.run([("k", None)]))
print(json.dumps(got))
"""


def compiled_in_this_process(_: object) -> list[str]:
    """Run in a worker: the kernels compiled or loaded in it."""
    return [k.name for k in jit.KERNELS if k.signatures]


def test_the_fork_server_loads_what_the_cache_holds_and_compiles_nothing(tmp_path):
    env = cli_env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    env["PYTHONPATH"] += os.pathsep + str(ROOT / "tests")  # this module, for the worker
    out = subprocess.run([sys.executable, "-c", SERVER], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == ["pose_kernels.carry"]
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "numba").rglob("*.nbi")) == \
        ["pose_kernels.carry"]


WAITER = """
import numpy as np
from vsexp.control import pose_kernels
from vsexp.geometry import jit
with jit.forced("compiled"):
    pose_kernels.carry(np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (2, 1, 1)),
                       np.empty((2, 4, 4)))
"""


def test_a_process_needing_a_kernel_another_is_compiling_waits_for_it(tmp_path):
    """Another process holds the kernel's lock file (as it does while compiling): this one says
    so at once and waits, then goes on once the lock is free."""
    import fcntl

    k = pose_kernels.carry
    where = tmp_path / "numba" / Path(k._cache._cache_path).relative_to(jit._CACHE)
    where.mkdir(parents=True)
    with open(where / f"{k.py_func.__qualname__}.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        proc = subprocess.Popen([sys.executable, "-c", WAITER], cwd=tmp_path, text=True,
                                env=cli_env(NUMBA_CACHE_DIR=str(tmp_path / "numba")),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            said = proc.stderr.readline()
            assert said == "vsexp: waiting for another process compiling pose_kernels.carry " \
                           "(about 1 s)\n", said
            assert proc.poll() is None  # still waiting
        except BaseException:
            proc.kill()
            raise
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert list(where.glob("pose_kernels.carry-*.nbi"))  # compiled: nothing was cached meanwhile
