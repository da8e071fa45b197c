"""Engine throughput in episode-steps per second, against a plain one-episode loop baseline.

Run by `make bench`. Throughput is reported as absolute numbers and as ratios against the
baseline measured in the same run (the machines are shared and noisy): the baseline is the same
point-IBVS law (4 points, true depth, current Jacobian, no history) written as a plain Python
loop over one episode with numpy 2-vectors and `np.linalg.pinv`, the way a first textbook
implementation reads.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVS, PBVS, IBVSEllipse, IBVSLines

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)


def _poses(B: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return START @ se3.exp(rng.normal(scale=[0.2, 0.2, 0.2, 0.05, 0.05, 0.2], size=(B, 6)))


def baseline(n_episodes: int = 5, niter: int = 200) -> tuple[float, int]:
    """The plain loop: one episode at a time, one step at a time. Returns (seconds, steps)."""
    P = np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.25, 0.0]])
    pstar = 512 + 200 * np.array([[-1, -1], [-1, 1], [1, 1], [1, -1.0]])
    fp = 800.0
    total = 0
    t0 = time.perf_counter()
    for T in _poses(n_episodes):
        for _ in range(niter):
            Ti = np.linalg.inv(T)
            Pc = (Ti[:3, :3] @ P.T).T + Ti[:3, 3]
            uv = fp * Pc[:, :2] / Pc[:, 2:3] + 512
            e = (pstar - uv).ravel()
            if np.linalg.norm(e) < 0.5:
                break
            rows = []
            for (u, v), Z in zip(uv - 512, Pc[:, 2], strict=True):
                rows.append([-fp / Z, 0, u / Z, u * v / fp, -(fp**2 + u**2) / fp, v])
                rows.append([0, -fp / Z, v / Z, (fp**2 + v**2) / fp, -u * v / fp, -u])
            vel = 0.08 * np.linalg.pinv(np.array(rows)) @ e
            T = T @ se3.exp(vel)
            total += 1
    return time.perf_counter() - t0, total


def measure(make, B: int, repeat: int) -> tuple[float, int]:
    """Best-of-repeat seconds and the episode-steps actually simulated."""
    best = np.inf
    for _ in range(repeat):
        servo = make(B)
        t0 = time.perf_counter()
        r = servo.run()
        best = min(best, time.perf_counter() - t0)
    return best, int(r.engine.steps.sum())


LAWS = {
    "ibvs": lambda B: IBVS(cam, pose0=_poses(B), record="none"),
    "pbvs": lambda B: PBVS(cam, pose0=_poses(B), record="none"),
    "lines": lambda B: IBVSLines(cam, pose0=se3.trans(0.5, 0.4, -1) @ se3.rz(0.4)
                                 @ se3.exp(np.random.default_rng(1).normal(scale=0.05,
                                                                           size=(B, 6))),
                                 record="none"),
    "ellipse": lambda B: IBVSEllipse(cam, pose0=se3.trans(0.5, 0.4, -1) @ se3.rz(0.4)
                                     @ se3.exp(np.random.default_rng(1).normal(scale=0.05,
                                                                               size=(B, 6))),
                                     record="none"),
}


def points(n: int):
    """Point IBVS on an n × n grid of the chapter's 0.5 m square, goal 1 m in front."""
    return lambda B: IBVS(cam, P=targets.mkgrid(n, 0.5), pose0=_poses(B),
                          posef=se3.trans(0, 0, 1), record="none")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    args = ap.parse_args()
    sizes = [1, 64, 1024] if args.quick else [1, 64, 1024, 8192]
    repeat = 1 if args.quick else 3

    t, n = baseline()
    base = n / t
    print(f"baseline: plain one-episode loop, point IBVS: {base:,.0f} episode-steps/s")
    print(f"{'law':10} {'B':>6} {'episode-steps/s':>16} {'x baseline':>11} {'us/ep-step':>11}")
    for B in sizes:
        t, n = measure(LAWS["ibvs"], B, repeat)
        print(f"{'ibvs':10} {B:>6} {n / t:>16,.0f} {n / t / base:>11.1f} {1e6 * t / n:>11.3f}")
    for law in ("pbvs", "lines", "ellipse"):
        B = 256 if args.quick else 1024
        t, n = measure(LAWS[law], B, repeat)
        print(f"{law:10} {B:>6} {n / t:>16,.0f} {n / t / base:>11.1f} {1e6 * t / n:>11.3f}")
    B = 256 if args.quick else 1024
    for n in (2, 4, 8):  # cost against the number of features (2 per point)
        t, r = measure(points(n), B, repeat)
        print(f"{f'ibvs {n * n}pt':10} {B:>6} {r / t:>16,.0f} {r / t / base:>11.1f} "
              f"{1e6 * t / r:>11.3f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak:,.0f} MiB")


if __name__ == "__main__":
    main()
