"""The optional ViSP baseline: `visp_ibvs.cpp` (vpServo) built against the installed ViSP.

ViSP is not on PyPI; Debian has it (`apt-get install libvisp-vs-dev`, ViSP 3.5 on bookworm).
Where its development files or a C++ compiler are missing, `measure` returns the reason as a
string and the bench prints it; nothing here fails `make bench`.
"""

from __future__ import annotations

import os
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
INCLUDE = "/usr/include/x86_64-linux-gnu"  # Debian's ViSP headers (vpConfig.h) without pkg-config
MISSING = "ViSP's development files are not installed (Debian: apt-get install libvisp-vs-dev)"


def build(source: Path = SOURCE, binary: Path = BINARY, modules: list[str] = MODULES,
          missing: str = MISSING) -> str | None:
    """Compile `source` into `binary` against the installed ViSP if the binary is missing or
    older than its source (pkg-config's flags where it knows ViSP, else `modules`); None when it
    is ready, else why it cannot be (`missing` where ViSP's headers are absent). The one build
    of every ViSP program of the benches (vpServo's here, the photometric example's in
    bench_photometric.py)."""
    if binary.exists() and binary.stat().st_mtime >= source.stat().st_mtime:
        return None
    cxx = shutil.which("c++") or shutil.which("g++")
    if cxx is None:
        return "no C++ compiler (c++ or g++) on PATH"
    flags = [f"-I{INCLUDE}", *modules]
    if shutil.which("pkg-config"):
        p = subprocess.run(["pkg-config", "--cflags", "--libs", "visp"], capture_output=True,
                           text=True)
        flags = p.stdout.split() if p.returncode == 0 else flags
    binary.parent.mkdir(parents=True, exist_ok=True)
    p = subprocess.run([cxx, "-O2", "-std=c++17", str(source), "-o", str(binary), *flags],
                       capture_output=True, text=True)
    if p.returncode != 0:
        if "visp3/" in p.stderr and "No such file" in p.stderr:
            return missing
        return f"building {source.name} against ViSP failed: {p.stderr.strip()[-300:]}"
    return None


def run(binary: Path, text: str, core: int | None = None) -> list[str] | str:
    """Run a built ViSP program with `text` on its stdin (pinned to `core` where given): the
    words of its stdout, or why it failed."""
    pin = None if core is None else (lambda: os.sched_setaffinity(0, {core}))
    p = subprocess.run([str(binary)], input=text, capture_output=True, text=True,
                       preexec_fn=pin)
    if p.returncode != 0:
        return f"{binary.name} failed (exit {p.returncode}): {p.stderr.strip()[-300:]}"
    return p.stdout.split()


def measure(poses: np.ndarray) -> tuple[float, float, int, str] | str:
    """Run the baseline from the camera poses (B, 4, 4): (wall s, CPU s, steps, ViSP's
    version), or why it cannot."""
    if (why := build()) is not None:
        return why
    lines = [f"{GAIN!r} {ETERM_PX / F_PX!r} {NITER} {len(poses)}",
             *(" ".join(map(repr, p)) for p in POINTS.tolist()),
             *(" ".join(map(repr, d)) for d in DESIRED.tolist()),
             *(" ".join(map(repr, T.ravel().tolist())) for T in poses)]
    out = run(BINARY, "\n".join(lines) + "\n")
    if isinstance(out, str):
        return out
    wall, cpu, steps, visp_version = out
    return float(wall), float(cpu), int(steps), visp_version
