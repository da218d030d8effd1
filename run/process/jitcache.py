"""Form compilation that an interruption cannot break.

FFCx's JIT cache marks a module as "being compiled" by creating ``<module>.c`` and as ready
by writing ``<module>.c.cached`` after the C compiler has finished. A process killed in
between (Ctrl-C, SIGTERM, SIGKILL, a full disk) leaves the ``.c`` file alone, and every later
process that needs the same forms waits for the ready file until it gives up with
``TimeoutError`` -- forever, until someone deletes the file by hand.

gaugeflow therefore compiles into its own cache directory (``$GAUGEFLOW_JIT_CACHE``, default
``$XDG_CACHE_HOME/gaugeflow/jit-<dolfinx>-<ffcx>``, i.e. ``~/.cache/gaugeflow/...``) and only
while holding an exclusive ``flock`` on ``<cache>/.lock``. The kernel releases that lock when
the holder exits in any way, SIGKILL included. Whoever holds the lock is the only process
compiling into the cache, so an entry without its ready file is stale by construction: it is
removed (``<module>.*``) before compiling. So is an entry whose ``.c`` is gone while its other
files are there (``.c.cached`` and the library, or FFCx's ``.c.failed``): FFCx would take it
for a cache miss, compile again and fail on the existing ready file (FileExistsError) in every
later process. Under MPI, rank 0 of the form's communicator takes
the lock and compiles (dolfinx compiles on rank 0 first and the other ranks then load from the
cache), so two concurrent jobs never compile into the same cache at once.
"""
from __future__ import annotations

import contextlib
import fcntl
import importlib.machinery
import importlib.util
import inspect
import os
from pathlib import Path

READY = ".c.cached"
_CLEAN: dict = {}     # cache -> its mtime when this process last left it without stale entries


def cache_dir() -> Path:
    env = os.environ.get("GAUGEFLOW_JIT_CACHE")
    if env:
        return Path(env).expanduser()
    import dolfinx
    try:
        import ffcx
        ffcx_version = ffcx.__version__
    except Exception:  # pragma: no cover
        ffcx_version = "unknown"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "gaugeflow" / f"jit-dolfinx{dolfinx.__version__}-ffcx{ffcx_version}"


def jit_options() -> dict:
    """dolfinx JIT options: our cache, and a generous wait for the rare legitimate case of
    another process's module being loaded while we look."""
    return {"cache_dir": str(cache_dir()), "timeout": 60}


def stale_entries(directory: Path) -> list[Path]:
    """Files of modules that are not complete: ``X.c`` without ``X.c.cached`` (the
    compilation never finished) or ``X.c.cached`` without ``X.c`` (FFCx needs both to take
    the module from the cache). One directory listing (a cache holds thousands of files)."""
    try:
        names = {e.name for e in os.scandir(directory) if e.is_file()}
    except OSError:
        return []
    stale = {n[:-2] for n in names if n.endswith(".c") and n[:-2] + READY not in names}
    stale |= {n[:-len(READY)] for n in names
              if n.endswith(READY) and n[:-len(READY)] + ".c" not in names}
    if not stale:
        return []
    return [directory / n for n in sorted(names) if n.partition(".")[0] in stale]


def load_ready(module_name: str, object_names, cache_dir):
    """A ready module (``X.c.cached`` next to its library) loaded straight from its file, or
    None when it is not ready. FFCx finds it with an ``importlib`` FileFinder that lists the
    whole cache directory for every module (17 ms for each of a run's forms at 11 000 files);
    its library's name is known, so nothing needs listing."""
    d = Path(cache_dir)
    if not (d / (module_name + READY)).exists():
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        so = d / (module_name + suffix)
        if so.exists():
            break
    else:
        return None
    loader = importlib.machinery.ExtensionFileLoader(module_name, str(so))
    spec = importlib.util.spec_from_file_location(module_name, so, loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return [getattr(module.lib, name) for name in object_names], module


def _install_fast_load():
    """FFCx's ``get_cached_module(module_name, object_names, cache_dir, timeout)`` (0.5 and
    0.9 alike) first takes a ready module through ``load_ready``; anything else (a miss, a
    module another rank is still compiling) goes to FFCx as before. Left alone if FFCx's
    function has another signature."""
    try:
        from ffcx.codegeneration import jit
    except ImportError:  # pragma: no cover
        return
    original = getattr(jit, "get_cached_module", None)
    if original is None or getattr(original, "_gaugeflow", False):
        return
    if list(inspect.signature(original).parameters) != ["module_name", "object_names",
                                                        "cache_dir", "timeout"]:
        return

    def get_cached_module(module_name, object_names, cache_dir, timeout):
        ready = load_ready(module_name, object_names, cache_dir)
        return ready if ready is not None else original(module_name, object_names,
                                                        cache_dir, timeout)
    get_cached_module._gaugeflow = True
    jit.get_cached_module = get_cached_module


@contextlib.contextmanager
def compiling(comm=None):
    """Hold the cache lock (on rank 0 of ``comm``) and clear stale entries first."""
    _install_fast_load()
    if comm is not None and comm.rank != 0:
        yield
        return
    d = cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd = os.open(d / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        from run.process.errors import InputError
        raise InputError(f"cannot use the form cache {d}: {e.strerror or e}; set "
                         "GAUGEFLOW_JIT_CACHE to a writable folder") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        # Only lock holders create entries, and each creation changes the directory's mtime:
        # if it is what it was when this process last left the cache in order, nobody has
        # compiled since and there is nothing stale (a listing of thousands of files is not
        # free, and a run compiles 10-20 forms)
        if _CLEAN.get(d) != d.stat().st_mtime_ns:
            for f in stale_entries(d):
                try:
                    f.unlink()
                except OSError:
                    pass
        try:
            yield
        except BaseException:
            _CLEAN.pop(d, None)     # (our own compilation may have been interrupted)
            raise
        _CLEAN[d] = d.stat().st_mtime_ns
    finally:
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
