"""Shared pieces of the benchmarks: quiet runs and the machine description."""
from __future__ import annotations

import os
import platform
from pathlib import Path

from mpi4py import MPI

from run.process import compat
from run import scene as scene_mod
from run.process.errors import RunStopped

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def scene(name: str, overrides=()):
    """A shipped scene (flat_twist_1d / flat_twist_2d) with overrides, without output files
    except energy.csv and summary.json."""
    base = ["output.vtk=false", "output.plots=false", "output.progress=1e9"]
    return scene_mod.load(SCENES / f"{name}.toml", base + list(overrides))


def run(sc, out: Path, on_snapshot=None, comm=MPI.COMM_WORLD):
    """Run a scene quietly; returns the Run (``.stop`` is set if it stopped early; its
    ``wall["total"]`` is the whole run's wall time)."""
    from run.driver.run import Run
    r = Run(sc, out, comm, echo=lambda *a, **k: None, overwrite=True)
    r.on_snapshot = on_snapshot
    try:
        r.execute()
    except RunStopped as stop:
        if stop.kind == "signal":
            raise          # Ctrl-C / SIGTERM stops the whole benchmark, not one case
    return r


def profile_process(args: list, ranks: int = 1, home=None, timeout: float = 7200) -> dict:
    """Run ``python3 -m run.bench.profile_one ARGS`` (under mpirun with ranks > 1) in a fresh
    process and return its PROFILE record, or {"error": the last line of stderr}."""
    import json
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    if home is not None:
        env["HOME"] = home
    cmd = [sys.executable, "-m", "run.bench.profile_one"] + list(args)
    if ranks > 1:
        cmd = [str(root / "run" / "mpi"), str(ranks)] + cmd   # (mpirun with this machine's flags)
    try:
        p = subprocess.run(cmd, cwd=root, env=env,
                           capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"did not finish within {timeout:.0f} s"}
    lines = [l for l in p.stdout.splitlines() if l.startswith("PROFILE ")]
    if p.returncode != 0 or not lines:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1][:200]}
    return json.loads(lines[-1][len("PROFILE "):])


def loaded_blas() -> str:
    """Real path of the BLAS library this process has mapped (PETSc and numpy load it)."""
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "blas" in line and "/" in line}
    except OSError:
        return ""
    paths = sorted(q for q in paths if "libblas" in q or "libopenblas" in q)
    return os.path.realpath(paths[0]) if paths else ""


def blas_threads(path: str | None = None) -> int | None:
    """OpenBLAS's thread count in this process (None for another BLAS)."""
    path = loaded_blas() if path is None else path
    if "openblas" not in path:
        return None
    import ctypes
    return int(ctypes.CDLL(path).openblas_get_num_threads())


def blas() -> str:
    path = loaded_blas()
    if "openblas" in path:
        return f"OpenBLAS ({blas_threads(path)} threads per rank)"
    if "/blas/" in path:
        return "reference BLAS"
    return os.path.basename(path) or "?"


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    v = compat.versions()
    mem = ""
    try:
        with open("/proc/meminfo") as fh:
            mem = f", {int(fh.readline().split()[1]) / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return (f"{cpu}, {os.cpu_count()} cores{mem}; Debian {v.get('debian', '?')}, "
            f"DOLFINx {v['dolfinx']}, PETSc {v['petsc']}, Python {v['python']}, {blas()}")
