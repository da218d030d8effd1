"""The form cache repairs what an interruption or a rank compiling on its own left behind
(run.process.jitcache): incomplete entries are removed under the lock, complete ones kept."""
from __future__ import annotations

from run.process import jitcache

SO = ".cpython-311-x86_64-linux-gnu.so"


def _entry(d, name, suffixes):
    for s in suffixes:
        (d / f"{name}{s}").write_text("x")


def test_incomplete_entries_are_stale_and_complete_ones_are_kept(tmp_path):
    _entry(tmp_path, "libffcx_forms_complete", [".c", ".c.cached", ".o", SO])
    # killed while compiling: the .c marker without its ready file
    _entry(tmp_path, "libffcx_forms_killed", [".c", ".o"])
    # the .c gone, the ready file there: FFCx would compile again and fail on .c.cached
    _entry(tmp_path, "libffcx_forms_noc", [".c.cached", ".o", SO])
    _entry(tmp_path, "libffcx_forms_failed", [".c.cached", ".c.failed", ".o", SO])
    stale = {p.name for p in jitcache.stale_entries(tmp_path)}
    assert not any(n.startswith("libffcx_forms_complete") for n in stale)
    for name, n in (("killed", 2), ("noc", 3), ("failed", 4)):
        assert len([s for s in stale if s.startswith(f"libffcx_forms_{name}.")]) == n, stale


def test_compiling_removes_the_stale_entries_first(tmp_path, monkeypatch):
    monkeypatch.setenv("GAUGEFLOW_JIT_CACHE", str(tmp_path))
    _entry(tmp_path, "libffcx_forms_noc", [".c.cached", SO])
    _entry(tmp_path, "libffcx_forms_complete", [".c", ".c.cached", SO])
    with jitcache.compiling():
        left = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert left == sorted(f"libffcx_forms_complete{s}" for s in (".c", ".c.cached", SO))


def test_a_ready_module_is_loaded_without_listing_the_cache(tmp_path, monkeypatch):
    """A form compiled once is loaded from its library's path on the next compile: FFCx's
    FileFinder (a listing of the whole cache per module) is not called; a module that is not
    ready is not taken."""
    import importlib.machinery

    import ufl
    from dolfinx.mesh import create_unit_square
    from mpi4py import MPI

    from run.process import compat

    monkeypatch.setenv("GAUGEFLOW_JIT_CACHE", str(tmp_path))
    mesh = create_unit_square(MPI.COMM_SELF, 2, 2)
    x = ufl.SpatialCoordinate(mesh)
    a = (x[0] * x[1] + 0.123456) * ufl.dx(domain=mesh)
    compat.compile_form(a)
    ready = [p.name[:-len(jitcache.READY)] for p in tmp_path.glob("*" + jitcache.READY)]
    assert ready
    assert jitcache.load_ready("libffcx_forms_nothere", [], tmp_path) is None

    def listing(*args, **kwargs):
        raise AssertionError("the cache directory was listed")
    monkeypatch.setattr(importlib.machinery.FileFinder, "find_spec", listing)
    form = compat.compile_form(a)
    assert form is not None
    assert sorted(p.name[:-len(jitcache.READY)]
                  for p in tmp_path.glob("*" + jitcache.READY)) == sorted(ready)
