"""The output folder of a run or a batch: checked before anything is computed, written
atomically, and watched while the run goes on.

* ``prepare`` (collective) refuses what cannot hold results (an existing file, a path below
  a file, a read-only place) and a non-empty folder unless ``--overwrite`` is given; with
  ``--overwrite`` exactly the files a run (or a batch) writes are removed first, so an old
  ``surface_0004.vtu`` can never sit next to a new summary. Other files are left alone.
* Every file except the growing ``energy.csv`` is written to a hidden temporary name and
  renamed into place, so a full disk or a signal never leaves a half-written summary.json or
  .vtu that looks complete; the temporary file is removed on failure.
* Write failures (a full disk, a folder that disappeared) do not raise on rank 0 alone, which
  would leave the other ranks waiting: the first failure is recorded and the time loop stops
  every rank together at its next step boundary (``failure``, checked in run.driver.stopping).
"""
from __future__ import annotations

import errno
import fnmatch
import os
import time
from dataclasses import dataclass
from pathlib import Path

from run.process.errors import InputError

#: what one run writes into its folder (removed by --overwrite, nothing else is)
RUN_FILES = ("summary.json", "energy.csv", "surface.pvd", "surface_*.vtu", "energy.png",
             "field.png", "defects.csv", "checkpoint.npz", "crash*.log", ".*.tmp")
#: what a batch writes next to its member folders
BATCH_FILES = ("batch.csv", "batch.md", "energies.png", "crash*.log", ".*.tmp")


FOLDER_REMOVED = "the folder was removed"


@dataclass
class OutputFailure:
    """The first write that failed."""

    path: Path
    reason: str          # strerror, e.g. "No space left on device"
    lost: bool = False   # the folder itself disappeared

    def describe(self) -> str:
        if self.lost and self.reason == FOLDER_REMOVED:
            return f"the output folder {self.path} disappeared"
        if self.lost:
            return f"{self.path} {self.reason}"
        return f"cannot write {self.path}: {self.reason}"


def _own(name: str, patterns) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _is_run_folder(d: Path) -> bool:
    return d.is_dir() and any((d / f).exists() for f in ("summary.json", "energy.csv"))


def check_path(path: Path, overwrite: bool, patterns=RUN_FILES, what: str = "--out",
               subruns: bool = False) -> list:
    """Rank-0 part of ``prepare``: returns the files to remove, raises InputError. With
    ``subruns`` (a batch folder) the run files inside member folders are removed too."""
    shown = str(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {shown} is an existing file, not a folder; choose a folder")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{what} {shown}: {parent} is a file, so nothing can be created below "
                         "it; choose another folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{what} {shown}: cannot create the folder: "
                         f"{e.strerror or e}; choose a writable place") from None
    probe = path / f".gaugeflow-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"{what} {shown}: the folder is not writable ({e.strerror or e}); "
                         "choose a writable place") from None
    entries = sorted(path.iterdir())
    if not entries:
        return []
    if not overwrite:
        mine = [e.name for e in entries if _own(e.name, patterns) or _is_run_folder(e)]
        kind = "the files of a previous run" if mine else "other files"
        example = ", ".join((mine or [e.name for e in entries])[:3])
        raise InputError(f"{what} {shown} is not empty: it holds {kind} ({example}"
                         f"{', ...' if len(entries) > 3 else ''}); choose another folder, or "
                         "pass --overwrite to replace a previous run's files (nothing else is "
                         "deleted)")
    remove = [e for e in entries if _own(e.name, patterns) and e.is_file()]
    if subruns:
        for d in entries:
            if _is_run_folder(d) and not d.is_symlink():
                remove += [e for e in d.iterdir() if _own(e.name, RUN_FILES) and e.is_file()]
    return remove


def out_argument(value: str | None, default: Path, what: str = "--out") -> Path:
    """The folder an entry point was given (``value``), or ``default`` if none was: an empty
    or blank value is refused (a shell variable that expanded to nothing must not become
    the default folder, or the working directory, without a word)."""
    if value is None:
        return Path(default)
    if not value.strip():
        raise InputError(f"{what} is empty ({value!r}); give the folder to write into, or "
                         f"leave {what} out for the default {default}")
    return Path(value)


def check_compare_out(path: Path, runs) -> None:
    """run.compare's folder must not be a run's or a batch's own (their energy.png and
    energies.png, summary.json are theirs) nor one of the compared runs."""
    path = Path(path)
    if not path.is_dir():
        return
    if _is_run_folder(path) or any(path.resolve() == Path(r).resolve() for r in runs):
        raise InputError(f"--out {path} is a run folder (it holds summary.json or energy.csv): "
                         "run.compare does not write into a run's files; choose another "
                         "folder, e.g. --out results/compare")
    if any((path / f).exists() for f in ("batch.csv", "batch.md")):
        raise InputError(f"--out {path} is a batch folder (batch.md, its own energies.png): "
                         "run.compare does not write over a batch's files; choose another "
                         "folder, e.g. --out results/compare")


def prepare(path, comm, overwrite: bool, patterns=RUN_FILES, what: str = "--out",
            subruns: bool = False) -> Path:
    """Check and create the folder (collective: rank 0 looks, every rank raises the same
    InputError). With ``overwrite`` the folder's own files are removed."""
    path = Path(path)
    msg = None
    if comm.rank == 0:
        try:
            for e in check_path(path, overwrite, patterns, what, subruns):
                e.unlink()
        except InputError as err:
            msg = str(err)
        except OSError as err:
            msg = f"{what} {path}: cannot remove the previous run's files ({err.strerror or err})"
    msg = comm.bcast(msg, root=0)
    if msg:
        raise InputError(msg)
    return path


_counter = [0]


def atomic_write(path, write, binary: bool = False, durable: bool = False):
    """Write ``path`` through ``write(fh)`` into a hidden temporary file next to it, then
    rename it into place (atomic on POSIX). ``durable``: the file is fsynced before the
    rename and the folder after it, so that the new file survives a crash of the machine
    (a checkpoint). Raises OSError; never leaves the temporary."""
    path = Path(path)
    _counter[0] += 1
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{_counter[0]}.tmp")
    try:
        with open(tmp, "wb" if binary else "w", **({} if binary else {"newline": ""})) as fh:
            write(fh)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
        if durable:
            _fsync_folder(path.parent)
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass


def _fsync_folder(folder: Path):
    try:
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass    # (a folder that cannot be synced: the rename itself has happened)


def atomic_text(path, text: str):
    atomic_write(path, lambda fh: fh.write(text))


class OutputFolder:
    """Rank 0's writer into one folder; failures are recorded, not raised (see module doc)."""

    def __init__(self, path: Path, rank: int = 0):
        self.path = Path(path)
        self.rank = rank
        self.failure: OutputFailure | None = None
        self.skipped: list[str] = []   # files that could not be written (for the stop message)

    # -- failures -------------------------------------------------------------------------------
    def _fail(self, target: Path, err: OSError):
        lost = not self.path.is_dir() or err.errno == errno.ENOENT
        if self.failure is None:
            self.failure = OutputFailure(self.path if lost else target,
                                         err.strerror or str(err), lost)
        self.skipped.append(target.name)

    def check(self, watched: Path | None = None, fd: int | None = None):
        """Notice a folder (or a growing file) that disappeared while the run goes on."""
        if self.rank != 0 or self.failure is not None:
            return
        if not self.path.is_dir():
            self.failure = OutputFailure(self.path, FOLDER_REMOVED, lost=True)
            return
        if watched is not None and fd is not None:
            try:
                gone = os.stat(watched).st_ino != os.fstat(fd).st_ino
            except OSError:
                gone = True
            if gone:
                self.failure = OutputFailure(
                    watched, "was removed or replaced by another program (is another run "
                    "writing into the same folder?)", lost=True)

    def settle(self, wait: float = 0.25):
        """``rm -r`` removes a folder's files before the folder: a check between the two sees
        only energy.csv gone. When the run stops with a watched file missing (removed, not
        replaced) while the folder is still there, look again for up to ``wait`` seconds: if
        the folder goes too, the failure is the lost folder's."""
        f = self.failure
        if self.rank != 0 or f is None or not f.lost or f.reason == FOLDER_REMOVED:
            return
        deadline = time.monotonic() + wait
        while self.path.is_dir() and not f.path.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        if not self.path.is_dir():
            self.failure = OutputFailure(self.path, FOLDER_REMOVED, lost=True)

    def recreate(self) -> bool:
        """Make the folder again (after it disappeared), to write what was computed."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            return True
        except OSError:
            return False

    # -- atomic writes ------------------------------------------------------------------------
    def atomic(self, name: str, write, binary: bool = False, durable: bool = False) -> bool:
        """Write ``name`` through ``write(fh)`` into a hidden temporary file, then rename it
        into place (``durable``: see atomic_write). Returns False (and records the failure)
        if it could not be written."""
        if self.rank != 0:
            return True
        target = self.path / name
        try:
            atomic_write(target, write, binary, durable)
            return True
        except OSError as e:
            self._fail(target, e)
            return False

    def write_text(self, name: str, text: str) -> bool:
        return self.atomic(name, lambda fh: fh.write(text))

    def write_vital(self, name: str, text: str, minimal: str | None = None) -> bool:
        """A file that must not be left stale (summary.json): atomically if possible; on a
        full disk, in place over the old version (whose space is freed first), and if even
        that fails, the ``minimal`` text in place."""
        if self.atomic(name, lambda fh: fh.write(text)):
            return True
        target = self.path / name
        for t in (text, minimal):
            if t is None:
                continue
            try:
                with open(target, "w") as fh:
                    fh.write(t)
                self.skipped = [x for x in self.skipped if x != name]
                return True
            except OSError:
                try:
                    with open(target, "w"):
                        pass
                except OSError:
                    pass
        return False

    def savefig(self, name: str, fig, **kw) -> bool:
        return self.atomic(name, lambda fh: fig.savefig(fh, format="png", **kw), binary=True)


class AppendLog:
    """A growing text file (energy.csv) written line by line without buffering; a line that
    cannot be written completely (a full disk) is cut off again, so the file always ends with
    a whole line, and nothing more is written to it."""

    def __init__(self, folder: OutputFolder, name: str, keep: int | None = None):
        """``keep``: continue the file after its first ``keep`` bytes (a restart; what
        follows them is cut off), instead of starting it empty."""
        self.folder = folder
        self.path = folder.path / name
        self.fd = None
        self.size = 0
        if folder.rank == 0:
            try:
                if keep is None:
                    self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                else:
                    self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o644)
                    os.ftruncate(self.fd, keep)
                    os.lseek(self.fd, keep, os.SEEK_SET)
                    self.size = keep
            except OSError as e:
                folder._fail(self.path, e)

    def write(self, text: str) -> bool:
        if self.fd is None:
            return self.folder.rank != 0
        data = text.encode()
        done = 0
        try:
            while done < len(data):
                done += os.write(self.fd, data[done:])
            self.size += done
            return True
        except OSError as e:
            self.folder._fail(self.path, e)
            try:
                os.ftruncate(self.fd, self.size)
            except OSError:
                pass
            self.close()
            return False

    def check(self):
        if self.fd is not None:
            self.folder.check(self.path, self.fd)

    def close(self):
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None
