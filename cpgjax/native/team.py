"""Teams of workers sharing one learner on the native backend (beyond the paper; `[sweep] workers`).

The NumPy implementation of cpgjax/trial.py's `share_weights` and `team_protocol`: M lanes
(`native.Lane`, consecutive in the sweep) each run their own robot, trial protocol, random draws
and eligibility traces, stepped in lockstep one learning step at a time (`Team.run`); after every
step the team's weights (w_c, w_mu, w_sigma) move by the sum ("sum") or the mean ("mean", over the
M workers) of its running workers' own increments of that step, and every running worker holds the
result; the team counts success and stops as one experiment over its workers' trials in the order
they ended (learning step, then lane: analysis/rundata.py's `_team_rows`). A worker whose update
diverged stops alone (its increment is 0: the kernel discarded it) and keeps the team's weights of
that step; a snapshot taken at a step holds the shared weights. With learning off (trial.learn = 0)
each lane keeps its own counters and stop rule, as in trial.team_protocol.

tests/test_native_team.py holds `team_counters` to trial.team_counters and `Team` to the JAX
engine's rule (trial.team_protocol's plain-loop reference, the shared increment re-derived from
each worker's own step).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

import cpgjax.native.kernel as kn
from cpgjax.native.lane import (
    CTR_DIVERGED,
    CTR_STOPPED,
    CTR_STREAK,
    CTR_SUCCESS,
    CTR_TRIAL,
    TRIAL_COLUMNS,
    Lane,
    RunResult,
    Snapshot,
)

WORKER_UPDATES = ("sum", "mean")  # cpgjax.trial.WORKER_UPDATES (tests hold them equal)
FELL = TRIAL_COLUMNS.index("fell")  # a trial record's fall flag


def team_counters(
    ended: np.ndarray, fell: np.ndarray, streak: int, success_trial: int, n_trials: int, success_trials: int
) -> tuple[int, int, int]:
    """One team's success bookkeeping over one step's trial ends (trial.team_counters, one team).

    ended, fell: (M,) bool in lane order, which workers ended a trial at this step and whether it
    was a fall (read only where ended). streak, success_trial (-1 = none yet), n_trials: the team's
    values before the step. Each end in lane order counts one team trial; a fall resets the streak,
    a fall-free end adds 1; the team succeeds at the first end where the streak reaches
    success_trials, its success trial the team's trial count there. Returns (streak, success_trial,
    n_trials) after the step."""
    for k in np.flatnonzero(ended):
        n_trials += 1
        streak = 0 if fell[k] else streak + 1
        if success_trial < 0 and streak >= success_trials:
            success_trial = n_trials
    return streak, success_trial, n_trials


class Team:
    """M lanes of one experiment sharing one learner (module docstring), stepped in lockstep.

    lanes: the team's `native.Lane`s in lane order, built from the same parameters (a sweep gives
    every worker of an experiment the same; the rules are the first one's), holding the team's
    counters (as a team's lanes do between steps: every running worker the team's streak and
    success trial, its own trial count). worker_update: "sum" or "mean". The lanes' states stay
    theirs (Lane.get_state / set_state): a team rebuilt from its lanes' states runs on bit for bit."""

    def __init__(self, lanes: Sequence[Lane], worker_update: str = "sum"):
        if worker_update not in WORKER_UPDATES:
            raise ValueError(f"worker_update must be one of {WORKER_UPDATES}, got {worker_update!r}")
        if not lanes:
            raise ValueError("a team needs at least one lane")
        self.lanes = list(lanes)
        self.mean = worker_update == "mean"
        lead = self.lanes[0]
        self.learn = bool(lead.cst[kn.C_LEARN] > 0)
        self.success_trials, self.after, self.without, self.max_trials, _ = lead._rules
        self._running = [k for k, ln in enumerate(self.lanes) if not ln.stopped]
        if self._running:  # the team's counters, carried between steps here (they are the lanes' too)
            c = self.lanes[self._running[0]].ctr
            self.streak, self.success = int(c[CTR_STREAK]), int(c[CTR_SUCCESS])
        self.n = sum(int(ln.ctr[CTR_TRIAL]) for ln in self.lanes)

    @property
    def stopped(self) -> bool:
        return not self._running

    def run(self, n_steps: int) -> list[RunResult]:
        """Up to n_steps learning steps of every running worker, fewer once the whole team has
        stopped; one RunResult per lane (its records, snapshots, steps and whether it stopped)."""
        M = len(self.lanes)
        records, snaps, steps = [[] for _ in range(M)], [[] for _ in range(M)], [0] * M
        for _ in range(n_steps):
            if not self._running:
                break
            for k in self._step(records, snaps):
                steps[k] += 1
        return [RunResult(records[k], snaps[k], steps[k], ln.stopped) for k, ln in enumerate(self.lanes)]

    def _step(self, records: list, snaps: list) -> list[int]:
        """One learning step of the running workers (their indices, returned): each its own
        `Lane.step`, then the team's protocol and shared weights (trial.step_batch's order)."""
        lanes, run = self.lanes, self._running
        old = [(lanes[k].lw[:2].copy(), float(lanes[k].st[kn.S_W_SIGMA])) for k in run]  # rows L_W_C, L_W_MU
        ends = []  # (worker, its snapshots before the step)
        for k in run:
            had = len(snaps[k])
            if lanes[k].step(records[k], snaps[k]):
                ends.append((k, had))
        moved = run
        if ends:  # the protocol moves only at trial ends
            moved = [k for k in run if not lanes[k].ctr[CTR_DIVERGED]]  # a diverged update adds nothing
            if self.learn:
                self._protocol(run, [(k, bool(records[k][-1][FELL])) for k, _ in ends])
        self._share(run, old, moved)
        for k, had in ends:  # re-take this step's snapshot with the shared weights
            if len(snaps[k]) > had:
                w_mu, w_c, w_sigma = lanes[k].weights
                snaps[k][had] = Snapshot(snaps[k][had].trial, w_mu, w_c, w_sigma)
        if ends:
            self._running = [k for k in run if not lanes[k].stopped]
        return run

    def _protocol(self, run: list[int], ends: list[tuple[int, bool]]) -> None:
        """trial.team_protocol after a step whose trials ended (worker, fell) in lane order: the
        team's streak, success trial and stop on every worker that ran the step."""
        M = len(self.lanes)
        ended, fell = np.zeros(M, bool), np.zeros(M, bool)
        for k, f in ends:
            ended[k], fell[k] = True, f
        self.streak, self.success, self.n = team_counters(
            ended, fell, self.streak, self.success, self.n, self.success_trials
        )
        n, success = self.n, self.success
        stop = (
            n >= self.max_trials or (success >= 0 and n >= success + self.after) or (success < 0 and n >= self.without)
        )
        for k in run:
            c = self.lanes[k].ctr
            c[CTR_STREAK], c[CTR_SUCCESS] = self.streak, success
            c[CTR_STOPPED] = int(bool(c[CTR_DIVERGED]) or stop)

    def _share(self, run: list[int], old: list, moved: list[int]) -> None:
        """trial.share_weights: every running worker's weights (`run`, before the step `old`) = its
        own before the step + the team's combined increment: the sum (or the mean over the M
        workers) of the increments of the workers in `moved` (those whose update was not discarded)."""
        lanes, before = self.lanes, dict(zip(run, old))
        d, d_sigma = np.zeros((2, old[0][0].shape[1])), 0.0
        for k in moved:
            d += lanes[k].lw[:2] - before[k][0]
            d_sigma += float(lanes[k].st[kn.S_W_SIGMA]) - before[k][1]
        if self.mean:
            d /= len(lanes)
            d_sigma /= len(lanes)
        for k, (w, w_sigma) in zip(run, old):
            np.add(w, d, out=lanes[k].lw[:2])
            lanes[k].st[kn.S_W_SIGMA] = w_sigma + d_sigma
