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
