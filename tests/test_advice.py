"""`vsexp plan`'s warnings and explanations: the noise floor of eterm, starts outside the image,
and the conventions a user would otherwise guess (each number checked against the real engine)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from scipy.stats import chi

from vsexp.cli import main
from vsexp.config.advice import (
    advise,
    noise_floor,
    start_view,
    starts_outside_image,
    stop_probability,
)
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import episode_params, expand
from vsexp.run.batch import run_chunk

RANDOM_STARTS = """
[controller]
niter = 1
fov = "{fov}"
[sweep.random]
count = 200
"initial.pose" = {{ perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 1.5, rotation = 2.0 }}
"""


def write(tmp_path: Path, text: str, name: str = "exp.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _run(exp, table):
    """The real engine on every episode of the table, in one chunk."""
    return run_chunk([episode_params(exp, row) for _, row in table.iterrows()],
                     table["seed"].to_numpy()).runs


def test_stop_probability_is_what_the_engine_does_at_the_goal(tmp_path: Path) -> None:
    """4000 episodes start at the goal and barely move (gain 1e-9): the fraction that stops at
    step 0 or 1 is chi.cdf(eterm/sigma, 8) per measurement, over two measurements."""
    text = ('[controller]\ngain = 1e-9\neterm = 1.0\nniter = 1\n[noise]\nsigma = 0.5\n'
            '[initial]\npose = "SE3(0,0,-1)"\n[sweep]\nrepeats = 4000\n')
    exp = load_experiment(write(tmp_path, text))
    table = expand(exp)
    converged = float(np.mean(_run(exp, table)["status"] == "converged"))
    p_step, p_stop = stop_probability(np.array([0.5]), np.array([1.0]), 8, np.array([1]))
    assert abs(p_step[0] - chi.cdf(2.0, 8)) < 1e-12
    assert abs(p_stop[0] - (1 - (1 - chi.cdf(2.0, 8)) ** 2)) < 1e-12
    assert abs(converged - p_stop[0]) < 4 * np.sqrt(p_stop[0] * (1 - p_stop[0]) / 4000)


def test_noise_floor_counts_only_the_episodes_below_it(tmp_path: Path) -> None:
    # default eterm 0.5 px, 4 points: the floor sigma*chi.ppf(0.05, 8) is 0.41 px at sigma =
    # 0.25 (below eterm: fine) and 0.83 px at sigma = 0.5 (above: warned)
    text = '[sweep]\nrepeats = 2\n[sweep.grid]\n"noise.sigma" = [0, 0.25, 0.5]\n'
    exp = load_experiment(write(tmp_path, text))
    (warning,) = noise_floor(exp, expand(exp))
    assert "below the noise floor in 2 of 6 episodes" in warning
    assert "noise.sigma = 0.5 px, m = 8" in warning
    assert f"{0.5 * chi.ppf(0.05, 8):.3g} px, is above eterm = 0.5 px" in warning
    p_step, p_stop = stop_probability(np.array([0.5]), np.array([0.5]), 8, np.array([200]))
    assert f"probability {p_step[0]:.2g}," in warning and f"at most {p_stop[0]:.2g}:" in warning
    assert f"Raise controller.eterm to {0.5 * chi.ppf(0.95, 8):.3g} px" in warning
    assert "fixed controller.niter" in warning
    # above the floor, another law, or no noise: nothing to say
    # (eterm = 0: a fixed niter, chosen on purpose)
    for extra in ("controller.eterm=2.0", "controller.eterm=0", "controller.type=pbvs",
                  "sweep.grid.noise.sigma=[0]"):
        exp = load_experiment(write(tmp_path, text), [extra])
        assert noise_floor(exp, expand(exp)) == [], extra


def test_noise_floor_uses_the_number_of_points(tmp_path: Path) -> None:
    # 16 points, m = 32: at sigma = 0.25 the floor is 0.25*chi.ppf(0.05, 32) = 1.1 px > 0.5
    exp = load_experiment(write(tmp_path, "[target]\nn = 4\n[noise]\nsigma = 0.25\n"))
    (warning,) = noise_floor(exp, expand(exp))
    assert "m = 32" in warning and "1 of 1 episode:" in warning


def test_start_view_matches_the_engine_step_zero(tmp_path: Path) -> None:
    """Random starts: the episodes flagged outside the image are exactly those the engine ends
    at step 0 as left_image (fov = 'fail'), and those flagged behind end as behind_camera."""
    exp = load_experiment(write(tmp_path, RANDOM_STARTS.format(fov="fail")))
    table = expand(exp)
    outside, behind = start_view(exp, table)
    runs = _run(exp, table)
    at_zero = runs["steps"].to_numpy() == 0
    np.testing.assert_array_equal(outside, at_zero & (runs["status"] == "left_image"))
    np.testing.assert_array_equal(behind, at_zero & (runs["status"] == "behind_camera"))
    assert 0 < outside.sum() < len(table) and 0 < behind.sum() < len(table)  # real cases
    note, back = starts_outside_image(exp, table)
    assert note.startswith(f"{outside.sum()} of 200 episodes start with a target point outside")
    assert "end at step 0 as left_image" in note
    assert back == (f"{behind.sum()} of 200 episodes start with a target point behind the "
                    "camera: they end at step 0 as behind_camera")


def test_fov_ignore_warns_with_the_count_and_what_to_do(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, RANDOM_STARTS.format(fov="ignore")))
    table = expand(exp)
    outside, _ = start_view(exp, table)
    note = starts_outside_image(exp, table)[0]
    first = table["episode_id"][np.argmax(outside)]
    assert note.startswith(f"{outside.sum()} of 200 episodes start with a target point outside "
                           f"the image (first: {first}) and controller.fov = 'ignore'")
    assert "set controller.fov = 'fail'" in note
    # a start that sees every point: no warning
    exp = load_experiment(write(tmp_path, "[controller]\nfov = \"ignore\"\n"))
    assert advise(exp, expand(exp)) == []


def test_start_view_follows_swept_cameras_and_targets(tmp_path: Path) -> None:
    """A wider image and a smaller target, side by side in one sweep.

    f' = 800 px, the camera 1.5 m in front of the target and 0.8 m to its right: the grid's
    left corners at x = -s/2 - 0.8 m project to u = u0 - 800 (s/2 + 0.8) / 1.5, i.e. -48 px
    for s = 0.5 m (outside), 464 px in a 2048-wide image (u0 = 1024), 59 px for s = 0.1 m.
    """
    text = ('[initial]\npose = "SE3(0.8,0,-1.5)"\n[sweep.zip]\n'
            '"camera.width" = [1024, 2048, 1024]\n"target.side" = [0.5, 0.5, 0.1]\n')
    exp = load_experiment(write(tmp_path, text))
    outside, behind = start_view(exp, expand(exp))
    np.testing.assert_array_equal(outside, [True, False, False])
    np.testing.assert_array_equal(behind, [False] * 3)
    exp = load_experiment(write(tmp_path, text.replace("0.8,0,-1.5", "0.5,0,-1.5"), "b.toml"))
    np.testing.assert_array_equal(start_view(exp, expand(exp))[0], [False] * 3)  # u = 112 px


def test_plan_prints_meanings_and_warnings(tmp_path: Path) -> None:
    text = RANDOM_STARTS.format(fov="ignore") + '[noise]\nsigma = 0.5\n'
    result = CliRunner().invoke(main, ["plan", str(write(tmp_path, text)), "--results",
                                       str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    out = result.output
    lines = {line.split(" = ")[0].strip(): line for line in out.splitlines() if " = " in line}
    assert "Cd_T_G (not a world-from-camera pose)" in lines["base.desired.pose"]
    assert "world-from-camera T_w_c" in lines["base.initial.pose"]
    assert "(swept: this base value is not used)" in lines["base.initial.pose"]
    assert "(swept" not in lines["base.controller.eterm"]
    assert "PBVS: norm of the remaining-motion twist" in lines["base.controller.eterm"]
    assert "(not read here)" in lines["base.photometric.grid"]
    assert "(not read here)" not in lines["base.controller.jacobian"]
    assert "uniform in the ball of radius translation (m, world frame)" in \
        lines["sweep.random.initial.pose.dist"]
    warnings = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 3  # noise floor, outside the image, behind the camera
    assert "controller.eterm is below the noise floor in 200 of 200 episodes" in warnings[0]
    assert re.search(r"warning: \d+ of 200 episodes start with a target point outside", out)


def test_main_help_states_the_conventions() -> None:
    out = CliRunner().invoke(main, ["--help"]).output
    flat = " ".join(out.split())
    assert "desired.pose is the goal seen from the desired camera (Cd_T_G), not a camera pose" \
        in flat
    assert "PBVS, the norm of the remaining-motion twist (m and rad), not pixels" in flat
    assert "uniform in the ball of radius t (m, world frame)" in flat
    assert 'controller.fov = "ignore" (the default) lets an episode start and run with target ' \
        "points outside the image" in flat


def test_the_world_from_camera_guess_for_desired_pose_says_what_it_is(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["plan", str(write(tmp_path, '[desired]\npose = '
                                                         '"SE3(0,0,-1)"\n'))])
    assert result.exit_code == 2
    assert "desired.pose is the goal seen from the desired camera (Cd_T_G), not a " \
        "world-from-camera pose; SE3(0,0,1) puts the goal 1 m ahead" in result.output


BLOCKS = """
[controller]
niter = 5
eterm = 0.05
[sweep]
repeats = 3
[sweep.grid]
"controller.fov" = ["ignore", "fail"]
"camera.f" = [8e-3, 1.5e-5, 10.0]
"noise.sigma" = [0.0, 0.5]
[sweep.random]
count = 20
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 1.5, rotation = 2.0 }
"""


def test_the_warnings_do_not_depend_on_the_batch_size(tmp_path: Path, monkeypatch) -> None:
    """A sweep of two structural groups (controller.fov) with every warning, its rows of both
    groups interleaved: advise() says the same, to the letter, whether the table is read 3 rows
    at a time (groups gathered across many blocks, batches split mid-group) or at once, for the
    whole table and for a plan's categorical one; the same per-row start views too."""
    from vsexp.config import advice
    from vsexp.run import runner

    exp = load_experiment(write(tmp_path, BLOCKS))
    tables = [expand(exp), runner.make_plan(exp, tmp_path / "results", None, None, 1.0).episodes]
    assert len(tables[1]) == len(tables[0]) == 720
    once = [advise(exp, t) for t in tables]
    views = [start_view(exp, t) for t in tables]
    monkeypatch.setattr(advice, "BATCH", 3)
    assert [advise(exp, t) for t in tables] == once
    for t, (outside, behind) in zip(tables, views, strict=True):
        small = start_view(exp, t)
        np.testing.assert_array_equal(small[0], outside)
        np.testing.assert_array_equal(small[1], behind)
    # every warning is there, so that each path is compared
    assert once[0] == once[1] and len(once[0]) == 6, once[0]
    for words in ("noise floor in 360 of 720", "smaller than a pixel", "more than 100 times",
                  "controller.fov = 'ignore'", "controller.fov = 'fail'", "behind the camera"):
        assert any(words in w for w in once[0]), words
    # nothing the goal image or the noise floor reads is swept: each group's first row answers
    # for all of its rows
    fixed = BLOCKS.replace('"camera.f" = [8e-3, 1.5e-5, 10.0]\n"noise.sigma" = [0.0, 0.5]\n',
                           "").replace("[sweep]", "[camera]\nf = 1.5e-5\n[noise]\nsigma = 0.5\n"
                                                  "[sweep]")
    exp = load_experiment(write(tmp_path, fixed, "fixed.toml"))
    table = runner.make_plan(exp, tmp_path / "results", None, None, 1.0).episodes
    small = advise(exp, table)
    monkeypatch.setattr(advice, "BATCH", 1 << 17)
    assert advise(exp, table) == small
    assert small[0].startswith("controller.eterm is below the noise floor in 120 of 120")
    assert small[1].startswith("120 of 120 episodes see the target at the desired view smaller"
                               " than a pixel (first: controller.fov=ignore,draw=0,rep=0")
