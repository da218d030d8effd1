"""The signal handler during set-up (run.process.signals) and the children it ends
(run.process.children), in this process: it raises Interrupted to abort the set-up; where
that exception would be swallowed (the signal landed in importlib's module-lock callback
``cb`` or a ``__del__``: Python prints "Exception ignored ... Traceback" and goes on, seen
under load on Debian 13) it raises it a moment later from SIGALRM instead, still during the
set-up (recording it alone let the set-up run on into the stepping and broke Debian 12's
test_sigterm_during_form_compilation_and_the_cache_afterwards). tests/test_faults.py sends
the real signals, to the real compiler."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from run.process import children, signals


@pytest.fixture
def fresh_state(monkeypatch):
    monkeypatch.setattr(signals, "_S", signals._State())
    previous = signal.getsignal(signal.SIGALRM)
    yield signals._S
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, previous)


def _frame(name, filename="<frozen importlib._bootstrap>"):
    return SimpleNamespace(f_code=SimpleNamespace(co_name=name, co_filename=filename))


def test_setup_signal_raises_in_ordinary_code(fresh_state):
    with pytest.raises(signals.Interrupted):
        signals._handler(signal.SIGTERM, _frame("_find_and_load"))   # (importlib, not cb)
    assert signals.requested() == signal.SIGTERM


def test_setup_signal_in_a_swallowing_callback_is_raised_just_after(fresh_state):
    signals._handler(signal.SIGTERM, _frame("cb"))           # returns: cb would swallow it
    assert signals.requested() == signal.SIGTERM and signals.count() == 1
    with pytest.raises(signals.Interrupted) as e:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2:
            time.sleep(0.001)
    assert e.value.signum == signal.SIGTERM
    assert time.monotonic() - t0 < 0.5


def test_no_deferred_raise_once_the_run_steps(fresh_state):
    signals._handler(signal.SIGTERM, _frame("__del__", "/x/weakref.py"))
    signals.set_mode("stepping")
    time.sleep(0.1)                                          # the alarm comes and does nothing
    assert signals.requested() == signal.SIGTERM


def test_stop_children_ends_the_grandchildren_not_the_other_sessions():
    """A child that runs a grandchild (as gcc runs cc1), and a child in its own session (as
    the watchdog): the first two end, the last one lives."""
    tree = subprocess.Popen([sys.executable, "-c", "import subprocess, sys; subprocess.run("
                             "[sys.executable, '-c', 'import time; time.sleep(60)'])"])
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             start_new_session=True)
    try:
        t0 = time.monotonic()
        while len(children.our_children()) < 2 and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        kids = children.our_children()
        assert tree.pid in kids and other.pid not in kids and len(kids) == 2
        grandchild = [k for k in kids if k != tree.pid][0]
        stopped = children.stop_children(grace=2.0)
        assert set(stopped) == set(kids)
        assert tree.wait(timeout=5) != 0
        assert not children._alive(grandchild)
        assert other.poll() is None
    finally:
        for p in (tree, other):
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
                p.wait()
