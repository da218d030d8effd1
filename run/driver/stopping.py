"""How a run stops: one collective per step at which a signal on any rank or a failed write on
rank 0 stops every rank together (``Synchronizer``), the signal's one line (``signal_stop``),
and the one line of a run stopped by its output (``output_stop``). The final writes that keep
what was computed are the run's (run.driver.run)."""
from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from run.process import signals
from run.process.errors import RunStopped


def signal_stop(signum, t: float | None, stepping: bool) -> RunStopped:
    """The stop of a signal: at t (the last accepted step) while stepping, else in set-up."""
    name = signals.name(signum)
    if t is None or not stepping:
        text = f"stopped by {name} during set-up, before the first step"
    else:
        text = (f"stopped by {name} at t={t:.6g}; every accepted step is in energy.csv "
                "and the last good state is kept")
    stop = RunStopped("signal", text, t)
    stop.collective_safe = stepping
    stop.signal = name
    stop.exit_code = signals.exit_code(signum)
    return stop


class Clock:
    """Rank 0's wall clock for the run: the time limit (time.limit minutes of stepping) and
    when a checkpoint is due (output.checkpoint_every steps, output.checkpoint_minutes)."""

    def __init__(self, limit_min: float, every_steps: int, every_min: float):
        self.start = self.last = time.monotonic()
        self.limit = 60.0 * limit_min
        self.every_steps, self.every_s = every_steps, 60.0 * every_min
        self.steps = 0

    def time_up(self) -> bool:
        return self.limit > 0 and time.monotonic() - self.start >= self.limit

    def due(self) -> bool:
        return ((self.every_steps > 0 and self.steps >= self.every_steps)
                or (self.every_s > 0 and time.monotonic() - self.last >= self.every_s))

    def written(self):
        self.last, self.steps = time.monotonic(), 0


def time_limit_stop(limit_min: float, t: float | None) -> RunStopped:
    return RunStopped("time-limit", f"the wall-clock limit time.limit = {limit_min:g} min was "
                      f"reached at t={t:.6g}; every accepted step is in energy.csv", t)


class Synchronizer:
    """The per-step collective of a run: ``comm``, its OutputFolder ``folder`` and EnergyLog
    ``log`` (whose writes rank 0 checks), the ``clock`` (None: no limit, no checkpoints)."""

    def __init__(self, comm, folder, log, clock: Clock | None = None):
        self.comm, self.folder, self.log, self.clock = comm, folder, log, clock

    def __call__(self) -> bool:
        """A signal on any rank, a failed write on rank 0 or rank 0's time limit stops every
        rank here, together (raises the RunStopped); returns whether a checkpoint is due
        (the same on every rank)."""
        rank0 = self.comm.rank == 0
        if rank0:
            self.log.check()
        failed = rank0 and self.folder.failure is not None
        ck = self.clock
        up = int(rank0 and ck is not None and ck.time_up())
        due = int(rank0 and ck is not None and ck.due())
        flags = np.array([signals.requested() or 0, int(failed), up, due], dtype=np.int64)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        sig, failed = int(flags[0]), int(flags[1])
        last = self.log.last
        if sig:
            raise signal_stop(sig, last["t"] if last else None, stepping=True)
        if failed:
            if rank0:
                self.folder.settle()   # (a folder half-way through rm -r: name the folder)
            msg = self.comm.bcast(self.folder.failure.describe() if rank0 else None, root=0)
            t = last["t"] if last else 0.0
            raise RunStopped("output-error", f"{msg} at t={t:.6g}", t)
        if flags[2]:
            raise time_limit_stop(ck.limit / 60.0 if ck else 0.0, last["t"] if last else 0.0)
        return bool(flags[3])


def output_stop(stop: RunStopped, comm, folder, log, lost: bool) -> RunStopped:
    """The one line for a run stopped by its output: what failed, what was kept."""
    n = len(log.rows) if log else 0
    msg = str(stop)
    if comm.rank == 0:
        skipped = sorted(set(folder.skipped) - {"energy.csv"})
        on_disk = log.written if log else 0
        if lost:
            msg += (f"; energy.csv was written again with what had been computed "
                    f"({n} rows), with the last state and summary.json")
        elif on_disk == n:
            msg += f"; kept: energy.csv with every accepted step ({n} row{'s' * (n != 1)})"
        else:
            msg += f"; kept: energy.csv with {on_disk} of the {n} rows"
        if skipped:
            msg += f"; not written: {', '.join(skipped)}"
        msg += ("; keep the output folder to one run while it writes into it" if lost else
                "; make room on the disk and run again")
    return RunStopped("output-error", comm.bcast(msg, root=0), stop.t)
