"""The signal handler during set-up (run.process.signals): it raises Interrupted to abort the
set-up, except inside the import machinery, where Python would print the exception as
"Exception ignored ... Traceback" instead of propagating it (a SIGTERM under load on Debian
13 hit the weakref callback of a module lock); there the signal is only recorded, and the run
stops at its next check (tests/test_faults.py runs the real signals)."""
from __future__ import annotations

import signal
from types import SimpleNamespace

import pytest

from run.process import signals


@pytest.fixture
def fresh_state(monkeypatch):
    monkeypatch.setattr(signals, "_S", signals._State())
    return signals._S


def _frame(filename):
    return SimpleNamespace(f_code=SimpleNamespace(co_filename=filename))


def test_setup_signal_raises_in_ordinary_code(fresh_state):
    with pytest.raises(signals.Interrupted):
        signals._handler(signal.SIGTERM, _frame("/project/run/problem/compose.py"))
    assert signals.requested() == signal.SIGTERM


def test_setup_signal_inside_the_import_machinery_is_recorded_not_raised(fresh_state):
    signals._handler(signal.SIGTERM, _frame("<frozen importlib._bootstrap>"))
    assert signals.requested() == signal.SIGTERM and signals.count() == 1
