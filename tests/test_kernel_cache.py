"""The kernels' disk cache is keyed by every kernel source file (`vsexp.geometry.jit`): a change
in a file that a kernel calls into, not only its own, recompiles it; and each compiled primitive
shared across files has one definition, which every kernel that needs it calls."""

from __future__ import annotations

import inspect
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from runner_helpers import cli_env

import vsexp
from vsexp.control import fused, metric_kernels, pose_kernels
from vsexp.geometry import jacobi, jit, kernels, rng, se3  # noqa: F401  (their kernels)

PACKAGE = Path(vsexp.__file__).parent


def _copy(tmp_path: Path) -> Path:
    """A copy of the package in tmp_path/vsexp (no caches)."""
    shutil.copytree(PACKAGE, tmp_path / "vsexp", ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path / "vsexp"


def _called(fn, seen=None) -> set:
    """The compiled functions fn calls, transitively (through the globals its code names)."""
    seen = set() if seen is None else seen
    py = getattr(fn, "py_func", fn)
    for name in py.__code__.co_names:
        value = py.__globals__.get(name)
        if isinstance(value, jit.Dispatcher) and value.py_func not in seen:
            seen.add(value.py_func)
            _called(value, seen)
    return seen


def test_every_file_a_kernel_calls_into_is_a_kernel_source():
    sources = set(jit.kernel_sources())
    assert len(jit.KERNELS) > 10
    for k in jit.KERNELS:
        files = {inspect.getfile(f) for f in _called(k) | {k.py_func}}
        assert files <= sources, (k.name, files - sources)
    # the constants the kernels read from other files: their files are hashed too
    for module in (se3, rng, fused):  # SMALL_ANGLE, SplitMix64's constants, and fused's own
        assert module.__file__ in sources


def test_the_key_changes_with_every_kernel_source_and_only_with_them(tmp_path):
    root = _copy(tmp_path)
    key = jit.sources_hash(str(root))
    assert key == jit.sources_hash(str(root))  # a function of the files alone
    files = jit.kernel_sources(str(root))
    assert {Path(f).relative_to(root).as_posix() for f in files} >= {
        "geometry/kernels.py", "geometry/rng.py", "geometry/se3.py", "control/fused.py",
        "control/pose_kernels.py", "control/metric_kernels.py", "geometry/jit.py"}
    for path in files:
        text = Path(path).read_bytes()
        Path(path).write_bytes(text + b"\n")
        assert jit.sources_hash(str(root)) != key, path
        Path(path).write_bytes(text)
    assert jit.sources_hash(str(root)) == key
    (root / "cli.py").write_text((root / "cli.py").read_text() + "\n")  # not a kernel source
    assert jit.sources_hash(str(root)) == key


CALL = """
import json
import numpy as np
from vsexp.geometry import jit
from vsexp.control import pose_kernels
T = np.tile(np.eye(4), (2, 1, 1))
T[:, 0, 3] = 1.0
motion, xi, vel = np.empty((2, 4, 4)), np.empty((2, 6)), np.empty((2, 6))
with jit.forced("compiled"):
    pose_kernels.fractional_moves(T, np.tile(np.eye(4), (2, 1, 1)), np.full(2, 0.5), motion, xi,
                                  vel)
print(json.dumps(motion[0].tolist()))
"""


def test_a_change_in_a_shared_primitive_recompiles_the_kernels_of_other_files(tmp_path):
    """fractional_moves (control/pose_kernels.py) calls the SE(3) exponential of
    geometry/kernels.py: changing that file alone must not leave its cached code in use."""
    root = _copy(tmp_path)
    env = cli_env(NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(tmp_path))

    def run() -> tuple[list, str]:
        out = subprocess.run([sys.executable, "-c", CALL], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout), out.stderr

    first, said = run()
    assert "compiling pose_kernels.fractional_moves" in said
    expected = np.eye(4)
    expected[0, 3] = 0.5  # half of the remaining motion, a translation
    np.testing.assert_array_equal(first, expected)
    again, said = run()
    assert again == first and "compiling" not in said  # loaded from the cache
    primitive = root / "geometry" / "kernels.py"
    text = primitive.read_text()
    assert text.count("1.0 - b * (yy + zz)") == 1
    primitive.write_text(text.replace("1.0 - b * (yy + zz)", "2.0 - b * (yy + zz)"))
    changed, said = run()
    assert "compiling pose_kernels.fractional_moves" in said
    assert changed[0][0] == 2.0  # the changed primitive's rotation, not the cached one's 1.0


def test_each_shared_primitive_is_the_one_its_callers_call():
    exp_callers = (kernels.compose_exp, pose_kernels.refine_poses,
                   pose_kernels.fractional_moves, fused.point_ibvs_steps,
                   fused.point_ibvs_steps_few)
    for k in exp_callers:
        assert kernels.exp_rows.py_func in _called(k), k.name
    for k in (kernels.point_jacobian, pose_kernels.refine_poses, fused.point_ibvs_steps):
        assert kernels.point_rows.py_func in _called(k), k.name
    for k in (kernels.solve_normal, fused.point_ibvs_steps, fused.point_ibvs_steps_few):
        assert kernels.ldl_solve.py_func in _called(k), k.name
    assert fused._mix.py_func is rng.mix  # SplitMix64: numpy's function, compiled
    for k in (fused.point_ibvs_steps, metric_kernels.image_path_step):
        assert metric_kernels._max_nan.py_func in _called(k), k.name
    # no kernel calls a second exponential, Jacobian or solve of its own
    names = {f.__name__ for k in jit.KERNELS for f in _called(k)}
    assert not names & {"_exp", "_coefficients", "_ldl_tile"}


def test_the_compiled_exponential_is_se3s():
    g = np.random.default_rng(3)
    v = g.normal(size=(300, 6)) * np.logspace(-9, 0.5, 300)[:, None]  # both branches
    D = np.empty((3, 4))
    for twist, T in zip(v, se3.exp(v), strict=True):
        jit.python_twin(kernels.exp_into)(*twist, D)
        np.testing.assert_allclose(D, T[:3], rtol=0, atol=2e-16 * 8)
