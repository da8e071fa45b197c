"""The optional ViSP baseline: `visp_ibvs.cpp` (vpServo) built against the installed ViSP.

ViSP is not on PyPI; Debian has it (`apt-get install libvisp-vs-dev`, ViSP 3.5 on bookworm).
Where its development files or a C++ compiler are missing, `measure` returns the reason as a
string and the bench prints it; nothing here fails `make bench`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "visp_ibvs.cpp"
BINARY = HERE / "out" / "visp_ibvs"

# The task of vsexp's default point IBVS (the chapter's): the 0.5 m square at Z = 0, in the
# order of `mkgrid(2, 0.5)`, seen at the desired pose as the 400 x 400 px square about the
# principal point by the default camera (f = 8 mm, 10 um pixels: 800 px), gain 0.08, 0.5 px.
POINTS = np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.25, 0.0]])
F_PX = 800.0
DESIRED = 200 / F_PX * np.array([[-1, -1], [-1, 1], [1, 1], [1, -1.0]])  # normalised x, y
GAIN, ETERM_PX, NITER = 0.08, 0.5, 200


# ViSP's modules that vpServo needs, for where its pkg-config file (Debian's libvisp-dev, which
# brings every module) is absent but the modules' own packages are there (libvisp-vs-dev)
MODULES = ["-lvisp_vs", "-lvisp_visual_features", "-lvisp_core"]
MISSING = "ViSP's development files are not installed (Debian: apt-get install libvisp-vs-dev)"


def build() -> str | None:
    """Compile the baseline if it is missing or older than its source; None when it is ready,
    else why it cannot be."""
    if BINARY.exists() and BINARY.stat().st_mtime >= SOURCE.stat().st_mtime:
        return None
    cxx = shutil.which("c++") or shutil.which("g++")
    if cxx is None:
        return "no C++ compiler (c++ or g++) on PATH"
    flags = MODULES
    if shutil.which("pkg-config"):
        p = subprocess.run(["pkg-config", "--cflags", "--libs", "visp"], capture_output=True,
                           text=True)
        flags = p.stdout.split() if p.returncode == 0 else MODULES
    BINARY.parent.mkdir(parents=True, exist_ok=True)
    p = subprocess.run([cxx, "-O2", "-std=c++17", str(SOURCE), "-o", str(BINARY), *flags],
                       capture_output=True, text=True)
    if p.returncode != 0:
        if "visp3/" in p.stderr and "No such file" in p.stderr:
            return MISSING
        return f"building {SOURCE.name} against ViSP failed: {p.stderr.strip()[-300:]}"
    return None


def measure(poses: np.ndarray) -> tuple[float, float, int, str] | str:
    """Run the baseline from the camera poses (B, 4, 4): (wall s, CPU s, steps, ViSP's
    version), or why it cannot."""
    if (why := build()) is not None:
        return why
    lines = [f"{GAIN!r} {ETERM_PX / F_PX!r} {NITER} {len(poses)}",
             *(" ".join(map(repr, p)) for p in POINTS.tolist()),
             *(" ".join(map(repr, d)) for d in DESIRED.tolist()),
             *(" ".join(map(repr, T.ravel().tolist())) for T in poses)]
    p = subprocess.run([str(BINARY)], input="\n".join(lines) + "\n", capture_output=True,
                       text=True)
    if p.returncode != 0:
        return f"{BINARY.name} failed (exit {p.returncode}): {p.stderr.strip()[-300:]}"
    wall, cpu, steps, visp_version = p.stdout.split()
    return float(wall), float(cpu), int(steps), visp_version
