"""Signals stop a run cleanly: SIGINT (Ctrl-C), SIGTERM (schedulers, ``kill``, and what
``mpirun`` forwards to every rank when it is interrupted), SIGHUP (a closed terminal),
SIGUSR1/SIGUSR2 (schedulers' warning before a time limit).

The entry points call ``install()``. What a signal does depends on the phase of the run:

* ``setup`` (parsing, mesh, form compilation): there is nothing to keep yet, so the handler
  ends the compiler FFCx may be running (run.process.children: it would go on and hold the
  run's stdout) and raises ``Interrupted`` at once; the run ends with summary.json saying
  ``stopped``. Where an exception raised by the handler would not propagate -- the signal
  landed in a weakref callback or ``__del__``, such as importlib's module-lock callback
  ``cb``, whose exception Python prints as "Exception ignored ... Traceback" and drops (seen
  under load on Debian 13) -- the handler records the signal and raises it ``DEFER`` s later
  from a SIGALRM, once that callback has returned (recording it alone let the set-up run
  on into the stepping: commit 25eee13).
* ``stepping``: the handler only records the signal and calls the registered callbacks (rank 0
  writes summary.json as ``stopped`` at once, because ``mpirun`` sends SIGKILL about a second
  after SIGTERM). The stepper then fails the nonlinear solve in progress on every rank alike,
  the time loop stops at the next step boundary (all ranks together), and the last good state,
  the plots and the final summary are written.
* ``final`` (the final writes): a further signal skips the optional write in progress (a
  picture, the last-state .vtu) by raising ``SkipOutput`` inside ``optional()``; writes are
  atomic, so nothing half-written is left, and summary.json is always written.

A run stopped by a signal exits with 128 + the signal number (130 for SIGINT, 143 for
SIGTERM, 129 for SIGHUP, 138/140 for SIGUSR1/2), the shell convention that batch scripts and schedulers use to tell
"killed" from "failed" (exit 3 is kept for runs the numerics stopped).
"""
from __future__ import annotations

import contextlib
import signal

# SIGUSR1/2: what schedulers send ahead of a time limit (Slurm --signal=USR1@120), and what
# PETSc's own handler would otherwise turn into an abort
HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)


class Interrupted(BaseException):
    """A signal arrived while there was nothing to finish (set-up). BaseException, so that no
    ``except Exception`` on the way swallows it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class SkipOutput(BaseException):
    """A further signal during an optional final write: skip that write."""


class _State:
    def __init__(self):
        self.installed = False
        self.mode = "setup"
        self.first: int | None = None     # the first signal received
        self.count = 0
        self.in_optional = 0
        self.callbacks: list = []
        self.previous = {}


_S = _State()


#: where an exception does not propagate: a weakref callback (importlib's module-lock ``cb``)
#: and finalizers; the names of the frame's code
SWALLOWING = ("cb", "__del__", "_remove", "_remove_dead_weakref")
DEFER = 0.01


def _swallowed(frame) -> bool:
    return frame is not None and frame.f_code.co_name in SWALLOWING


def _raise_setup(signum, frame):
    """Set-up: end the compiler children, raise Interrupted -- or, where it would be
    swallowed, raise it DEFER s later (SIGALRM)."""
    if _swallowed(frame):
        signal.signal(signal.SIGALRM, _deferred)
        signal.setitimer(signal.ITIMER_REAL, DEFER)
        return
    from run.process import children
    children.stop_children()
    raise Interrupted(signum)


def _deferred(_signum, frame):
    """SIGALRM: the set-up signal that landed where it would have been swallowed."""
    if _S.first is not None and _S.mode == "setup":
        _raise_setup(_S.first, frame)


def _handler(signum, frame):
    _S.count += 1
    if _S.first is None:
        _S.first = signum
    if _S.mode == "setup":
        _raise_setup(signum, frame)
        return
    if _S.mode == "stepping":
        for cb in list(_S.callbacks):
            try:
                cb(signum)
            except Exception:   # a callback must never turn a clean stop into a crash
                pass
        return
    # final writes
    if _S.in_optional:
        raise SkipOutput()


def install():
    """Install the handlers (entry points only; the main thread, after PETSc started: PETSc
    installs its own handlers, which abort the process)."""
    if _S.installed:
        return
    for s in HANDLED:
        _S.previous[s] = signal.getsignal(s)
        signal.signal(s, _handler)
    # a closed stdout (``python3 -m run ... | head``) is an EPIPE write error that the echo
    # handles, as in any Python program, not a signal that PETSc turns into an abort
    _S.previous[signal.SIGALRM] = signal.getsignal(signal.SIGALRM)
    _S.previous[signal.SIGPIPE] = signal.getsignal(signal.SIGPIPE)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    _S.installed = True


def uninstall():
    signal.setitimer(signal.ITIMER_REAL, 0)
    for s, h in _S.previous.items():
        # a handler installed from C (PETSc's) reads back as None: the default then
        signal.signal(s, h if h is not None else signal.SIG_DFL)
    _S.previous.clear()
    _S.installed = False
    reset()


def reset():
    _S.mode, _S.first, _S.count, _S.in_optional = "setup", None, 0, 0
    _S.callbacks.clear()


def installed() -> bool:
    return _S.installed


def requested() -> int | None:
    """The first signal received (None if none)."""
    return _S.first


def count() -> int:
    return _S.count


def set_mode(mode: str):
    assert mode in ("setup", "stepping", "final")
    _S.mode = mode


def on_signal(callback):
    """Call ``callback(signum)`` from the handler while stepping (no MPI in there!)."""
    _S.callbacks.append(callback)


def remove_callback(callback):
    if callback in _S.callbacks:
        _S.callbacks.remove(callback)


@contextlib.contextmanager
def optional():
    """An optional final write: a signal during it skips it (``SkipOutput``)."""
    _S.in_optional += 1
    try:
        yield
    finally:
        _S.in_optional -= 1


def name(signum: int) -> str:
    return signal.Signals(signum).name


def exit_code(signum: int) -> int:
    return 128 + int(signum)
