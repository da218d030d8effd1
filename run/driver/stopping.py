"""How a run stops (mixed into run.evolve.Run): one collective per step at which a signal on
any rank or a failed write on rank 0 stops every rank together (``_sync``), the signal's one
line, and the final writes -- the last good state, the plots, summary.json -- that keep what
was computed whatever stopped the run (a signal, a full disk, a failed solve)."""
from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from run.process import signals
from run.output import writers
from run.process.errors import RunStopped


class Stopping:
    """Needs of the host (Run): comm, rank, folder, log, stepper, snapshots, summary_writer,
    last_row, phase, status, stop, wall."""

    def _signal_now(self, signum):
        """From the signal handler (rank 0 writes; nothing collective): summary.json says
        stopped at once, in case the process is killed before the final writes."""
        if self.rank != 0 or self.folder is None:
            return
        status, stop = self.status, self.stop
        self.status, self.stop = "stopped", self._signal_stop(signum)
        try:
            self.summary_writer.write()
        finally:
            self.status, self.stop = status, stop

    def _signal_stop(self, signum) -> RunStopped:
        t = self.last_row["t"] if self.last_row else None
        name = signals.name(signum)
        if t is None or self.phase != "stepping":
            text = f"stopped by {name} during set-up, before the first step"
        else:
            text = (f"stopped by {name} at t={t:.6g}; every accepted step is in energy.csv "
                    "and the last good state is kept")
        stop = RunStopped("signal", text, t)
        stop.collective_safe = self.phase == "stepping"
        stop.signal = name
        stop.exit_code = signals.exit_code(signum)
        return stop

    def _sync(self):
        """One collective per step: a signal on any rank, or a failed write on rank 0, stops
        every rank here, together."""
        if self.log is not None and self.rank == 0:
            self.log.check()
        failed = self.rank == 0 and self.folder.failure is not None
        flags = np.array([signals.requested() or 0, int(failed)], dtype=np.int64)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        sig, failed = int(flags[0]), int(flags[1])
        if sig:
            raise self._signal_stop(sig)
        if failed:
            if self.rank == 0:
                self.folder.settle()   # (a folder half-way through rm -r: name the folder)
            msg = self.comm.bcast(self.folder.failure.describe() if self.rank == 0 else None,
                                  root=0)
            t = self.last_row["t"] if self.last_row else 0.0
            raise RunStopped("output-error", f"{msg} at t={t:.6g}", t)

    def _finish(self):
        """Collective part first (last state, ranges, counters), then rank 0 writes: the last
        good state, the plots, summary.json. A further signal skips the optional writes."""
        t1 = time.perf_counter()
        if self.stepper is not None:
            self.stepper.release_options()
        if self.log is not None and self.rank == 0:
            self.log.check()
            self.log.close()
        folder = self.folder
        lost = self.rank == 0 and folder.failure is not None and folder.failure.lost
        if lost and folder.recreate():
            # the folder disappeared during the run: write what was computed again
            folder.write_text("energy.csv", self.log.text() if self.log else "")
            self.snapshots.pvd.clear()   # the snapshot files went with the folder
        last = None
        if self.phase == "stepping" and self.stop is not None and self.last_row is not None:
            self.stepper.restore()
            # the last state is already on disk if it was the last snapshot (written: rank 0
            # knows; every rank must take the same decision, since gathering is collective)
            states = self.snapshots.states
            done = bool(states) and abs(states[-1]["t"] - self.last_row["t"]) < 1e-14 and \
                states[-1].get("written", True)
            done = self.comm.bcast(done, root=0)
            if not done:
                last = self.snapshots.gather(self.last_row["t"], self.last_row["energy"])
        if self.phase != "broken" and getattr(self, "problem", None) is not None:
            self.summary_writer.collect()
        if self.stop is not None and self.stop.kind == "output-error":
            self.stop = self._output_stop(lost)
        if self.rank == 0:
            try:
                with signals.optional():
                    self.snapshots.write(last, tag="last")
            except signals.SkipOutput:
                folder.skipped.append("surface_last.vtu")
            # the complete summary before the pictures (which take longest): a run killed
            # now (mpirun sends SIGKILL ~1 s after SIGTERM) still has it
            self.summary_writer.write()
            try:
                writers.Plots(self).write(self.snapshots)
            except signals.SkipOutput:
                folder.skipped += ["energy.png", "field.png"]
        self.wall["output_plots"] = time.perf_counter() - t1
        self.wall["total"] = time.perf_counter() - self.wall["start"]
        self.summary = self.summary_writer.write()

    def _output_stop(self, lost: bool) -> RunStopped:
        """The one line for a run stopped by its output: what failed, what was kept."""
        n = len(self.log.rows) if self.log else 0
        msg = str(self.stop)
        if self.rank == 0:
            skipped = sorted(set(self.folder.skipped) - {"energy.csv"})
            on_disk = self.log.written if self.log else 0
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
        return RunStopped("output-error", self.comm.bcast(msg, root=0), self.stop.t)
