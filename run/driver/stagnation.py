"""Stagnating steps: an adaptive run whose step stays far below what its dynamics need, so
that it would crawl towards t_end for hours (stop kind ``stagnated``, exit 3).

Two signatures, both of a step held down by something other than the scheme's truncation
error (which shrinks with the step, so that the controller lets a relaxing flow's step grow):

* the floor: ``FLOOR_STEPS`` consecutive steps below ``FLOOR`` x time.dt_min (the controller
  keeps retrying just above the smallest step it may take);
* the pace: over each block of ``BLOCK`` steps the mean step a_k = (t_k - t_{k-1}) / BLOCK;
  the run stagnates when a_k has not grown by 2x over the block before (a_k <= 2 a_{k-1}),
  a_k is below time.dt_max / 10 (a step at dt_max is the user's choice, e.g. a long run to
  its steady state), and at that pace t_end is more than A x the steps so far away:
  (t_end - t) / a_k > A n, A = limits.max_steps_ahead (100; 0 switches this off for a run
  that really needs that many steps of one size).

Measured (flat_qtensor_1d.toml, BDF5, rtol = atol = 1e-12, error_control = "all": Newton's
error in mu, ~ M^-1 F at snes_atol, is above the tolerance at any step): the step wanders
between 1e-7 and 1e-5 with no rejections, 15000 steps reach t = 0.035 in 40 s, and the
projection stays at 4e6 steps for the whole run; a converging run's projection falls with
every block (the same scene with "differential": 3.6e4 after 200 steps, 630 at the end, 613
steps in all). Fixed steps (time.adaptive = false) are the user's schedule and are not
judged here (limits.max_steps bounds them up front).
"""
from __future__ import annotations

import time

from run.driver.checks import StateCheck
from run.process.errors import RunStopped

FLOOR, FLOOR_STEPS = 10.0, 100
BLOCK = 2000


class Stagnation(StateCheck):
    """The two signatures above for a scene's [time] section ``tm`` (t_end, dt_min, dt_max,
    the tolerances) with the error control ``error_control`` the run uses (for the advice)
    and ``ahead`` = limits.max_steps_ahead (0: the pace is not judged)."""

    def __init__(self, tm, error_control: str, ahead: int, clock=time.perf_counter):
        self.tm, self.error_control, self.ahead, self.clock = tm, error_control, ahead, clock
        self.n = 0
        self.at_floor = 0
        self.block_start = (0.0, clock())     # (t, wall) at the start of the block
        self.pace = None                      # the previous block's mean step

    def check(self, step):
        tm = self.tm
        self.n += 1
        self.at_floor = self.at_floor + 1 if step.dt < FLOOR * tm.dt_min else 0
        if self.at_floor >= FLOOR_STEPS:
            return self._stop(step, f"the last {self.at_floor} steps stayed below "
                              f"{FLOOR:g} x time.dt_min = {FLOOR * tm.dt_min:.3g}",
                              "lower time.dt_min if the run really needs these steps")
        if self.n % BLOCK or not self.ahead:
            return None
        t0, wall0 = self.block_start
        now = self.clock()
        self.block_start = (step.t_new, now)
        pace, previous = (step.t_new - t0) / BLOCK, self.pace
        self.pace = pace
        if previous is None or pace > 2 * previous or pace >= tm.dt_max / 10 or pace <= 0:
            return None
        ahead = (tm.t_end - step.t_new) / pace
        if ahead <= self.ahead * self.n:
            return None
        hours = ahead * (now - wall0) / BLOCK / 3600
        return self._stop(step, f"the last {BLOCK} steps advanced t by {step.t_new - t0:.3g} "
                          f"(mean step {pace:.3g}, {tm.dt_max / pace:.2g}x below time.dt_max, "
                          f"not growing), and at this pace t_end = {tm.t_end:g} is "
                          f"{ahead:.2g} steps (~{hours:.2g} h) away, more than "
                          f"limits.max_steps_ahead = {self.ahead} x the {self.n} taken",
                          "set limits.max_steps_ahead = 0 if the run really needs these steps")

    def state(self) -> dict:
        """What a checkpoint keeps (the block's wall clock starts again on a restart: it
        only feeds the estimate of the hours left)."""
        return {"n": self.n, "at_floor": self.at_floor, "block_t": self.block_start[0],
                "pace": self.pace}

    def restore(self, state: dict):
        self.n, self.at_floor, self.pace = state["n"], state["at_floor"], state["pace"]
        self.block_start = (state["block_t"], self.clock())

    def _stop(self, step, what: str, escape: str) -> RunStopped:
        tm = self.tm
        if self.error_control == "all":
            advice = ("with time.error_control = \"all\" the estimate includes the algebraic "
                      "mu, whose error at these tolerances is Newton's, not the scheme's: use "
                      "time.error_control = \"differential\" (\"auto\" does below "
                      f"atol = 1e-10), or looser time.rtol/atol; {escape}")
        else:
            advice = ("the error estimate does not shrink with the step (solver noise or a "
                      "near-singular state): loosen time.rtol/atol, try time.scheme = "
                      f"\"euler\" or \"bdf2\", look at the last snapshot; {escape}")
        # (at the last accepted step: the step just taken is sound but is not kept)
        return RunStopped(
            "stagnated",
            f"the steps stagnate at t={step.t:.6g} (time.rtol = {tm.rtol:g}, time.atol = "
            f"{tm.atol:g}): {what}; {advice}", step.t)
