"""The in-process closed loop: one episode of any scenario in simulated time.

The stack's own pieces wired without a bus: the scenario's world (what the sim
bridge steps), read as the State a bridge publishes; its observer; its
disturbance schedule, whose disturbances the world applies at once; a plan
source (the AIP or a fixed plan); M3P2I on the rollout backend; the
scenario's tracker for the result fields. The world steps at its fine
timestep and the controller runs every ``control_period`` s of sim time on the
latest State. The episode ends when the observation says done (the scenario's
``done`` factor and value), when the tracker aborts it (an object left the
arena), when the plan source has nothing, or at the timeout; after a success
the scenario's ``settle`` command is held before the final State is read.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.m3p2i.controller import M3P2I, Evaluator, StepResult
from ..core.m3p2i.evaluate import LocalEvaluator
from ..core.m3p2i.rollout import RolloutBackend
from ..core.scenario import BoundSkills, FieldError, Scenario, World, state_message
from ..core.types import Array, CostSpec, EnvState
from ..schemas.messages import Observation, ResetRequest, State
from .episode_record import EpisodeRecord
from .plan_sources import PlanSource
from .render.traces import BestSamples

__all__ = ["EpisodeResult", "Policy", "ProgressFn", "StepFn", "StepRecord", "run_episode"]

log = logging.getLogger("m3p2i.loop")

#: Robot name of the in-process episode's messages.
ROBOT = "local"

#: Called after every controller step: (the new State, observation, weight shares).
ProgressFn = Callable[[State, Mapping[str, int], Mapping[str, float]], None]


@dataclass
class StepRecord:
    """One controller step for the video and the plots: the State it planned from, the
    specs it sampled (in the order of ``result.report``'s shares), its result and each
    alternative's best sample's controls (T, nu) by key."""

    state: State
    specs: tuple[CostSpec, ...]
    result: StepResult
    best: dict[str, Array]


#: Called after every controller step with its :class:`StepRecord`.
StepFn = Callable[[StepRecord], None]

#: Another controller in place of M3P2I (``bench peers-quality``): (the plan's bound
#: skills, the rollout state (nstate,), the environment) -> (command (nu,), weight shares).
Policy = Callable[[BoundSkills, Array, EnvState], tuple[Array, Mapping[str, float]]]


@dataclass
class EpisodeResult:
    """The outcome of one episode (times in sim seconds).

    fields: the scenario's result fields (errors, collisions, ...; its tracker's);
    end: why it ended (``success``, ``timeout``, ``no plan`` or the abort reason).
    """

    scenario: str
    case: str
    success: bool
    time: float
    fields: dict[str, Any]
    controller_hz_median: float
    iteration_ms_median: float
    alternatives_seen: list[str]
    plans: list[dict[str, Any]]
    end: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    share_history: list[dict[str, float]] = field(default_factory=list)

    def value(self, name: str) -> Any:
        """A result field by name: the common ones or the scenario's."""
        if name in self.fields:
            return self.fields[name]
        return getattr(self, name)

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "case": self.case,
            "success": self.success,
            "time": round(self.time, 4),
            **self.fields,
            "controller_hz_median": self.controller_hz_median,
            "iteration_ms_median": self.iteration_ms_median,
            "alternatives_seen": self.alternatives_seen,
            "plans": self.plans,
            "end": self.end,
            "config": self.config,
        }


def _apply_due(world: World, due: list[Any], on_applied: Callable[[Any], None]) -> bool:
    """Apply the disturbances ``due`` to ``world``; True if any was applied."""
    applied = False
    for d in due:
        try:
            world.apply_disturbance(d)
        except FieldError as exc:
            log.warning("disturbance %s %s refused: %s", d.kind, d.target, exc)
            continue
        on_applied(d)
        applied = True
        log.info("disturbance %s %s at t=%.2f s", d.kind, d.target, d.sim_time)
    return applied


def run_episode(
    scenario: Scenario,
    request: ResetRequest,
    plan_source: PlanSource,
    *,
    seed: int | None = None,
    timeout: float | None = None,
    nthread: int | None = None,
    progress: ProgressFn | None = None,
    backend: RolloutBackend | None = None,
    on_step: StepFn | None = None,
    policy: Policy | None = None,
) -> EpisodeResult:
    """Run the episode ``request`` asks for (case, seed, options) with ``plan_source``.

    ``seed``: the controller's sampler seed (default: the request's);
    ``timeout``: sim seconds (default: the scenario's); ``backend``: a rollout
    backend to reuse across episodes (else one is made and closed here);
    ``on_step``: sees each controller step (:class:`StepRecord`; the video, the plots);
    ``policy``: a controller in place of M3P2I (``seed``, ``backend`` and ``on_step``
    are then unused). :class:`FieldError` if the scenario refuses the request.
    """
    cfg = scenario.cfg
    cc = cfg.controller
    limit = scenario.default_timeout if timeout is None else timeout
    world = scenario.new_world(request)
    observer = scenario.observer()
    schedule = scenario.disturbance_schedule(ROBOT)
    record = EpisodeRecord(scenario)
    own_backend = backend is None
    if backend is None:
        backend = RolloutBackend.for_controller(scenario.rollout_model, cc, 2, nthread)
    iterate = _Iteration(scenario, M3P2I(cc, seed=request.seed if seed is None else seed),
                         backend, on_step, policy)  # fmt: skip
    seq = 0

    def read() -> State:
        nonlocal seq
        seq += 1
        return state_message(world.read(), scenario.name, robot=ROBOT, seq=seq)

    shares: list[dict[str, float]] = []
    state = read()
    try:
        while state.sim_time < limit - 1e-9:
            obs = observer(state)
            extras = observer.planner_extras(state)
            if schedule is not None:
                message = Observation(
                    seq=seq, sim_time=state.sim_time, robot=ROBOT, episode=state.episode,
                    values=obs, extras=extras,
                )  # fmt: skip
                due = schedule.on_state(state) + schedule.on_observation(message)
                if _apply_due(world, due, record.tracker.on_disturbance):
                    state = read()
                    obs = observer(state)
                    extras = observer.planner_extras(state)
            if record.observe(state, obs):
                break
            specs = list(plan_source(state.sim_time, obs, extras))
            if not specs:
                log.warning("the plan source gave no alternatives at t=%.2f s", state.sim_time)
                record.end = "no plan"
                break
            record.on_plan(state.sim_time, [(s, s.action) for s in specs])
            command, sh = iterate(state, specs)
            shares.append(dict(sh))
            record.tracker.on_shares(state.sim_time, sh)
            world.step(command, cfg.control_period)
            state = read()
            if progress is not None:
                progress(state, obs, sh)
    finally:
        if own_backend:
            backend.close()
    end = record.end_state or state
    final = state
    settle = scenario.settle() if record.success else None
    if settle is not None:
        command, duration = settle
        world.step(command, duration)
        final = read()
    med = float(np.median(iterate.ms)) if iterate.ms else 0.0
    return EpisodeResult(
        scenario=scenario.name,
        case=request.case,
        success=record.success,
        time=end.sim_time,
        fields=record.tracker.result(end, final),
        controller_hz_median=round(1000.0 / med, 2) if med > 0 else 0.0,
        iteration_ms_median=round(med, 3),
        alternatives_seen=record.seen,
        plans=record.plans,
        end=record.end,
        share_history=shares,
    )


class _Iteration:
    """One controller iteration of the in-process loop on a State and a plan's specs:
    M3P2I (or ``policy``) on the scenario's rollout state, timed (``ms``)."""

    def __init__(
        self,
        scenario: Scenario,
        ctrl: M3P2I,
        backend: RolloutBackend,
        on_step: StepFn | None,
        policy: Policy | None,
    ) -> None:
        self.scenario, self.ctrl, self.backend = scenario, ctrl, backend
        self.on_step, self.policy = on_step, policy
        self.ms: list[float] = []

    def __call__(self, state: State, specs: list[CostSpec]) -> tuple[Array, Mapping[str, float]]:
        """The command (nu,) for ``state`` and the alternatives' weight shares."""
        sc = self.scenario
        sampled = sc.sampled(specs)
        bound = sc.skills(sampled)
        state0 = sc.rollout_state(state.qpos, state.qvel, state.sim_time)
        env = sc.env(state.extras, state.sim_time)
        t0 = time.perf_counter()
        if self.policy is not None:
            command, shares = self.policy(bound, state0, env)
            self.ms.append((time.perf_counter() - t0) * 1e3)
        else:
            # one period after the last in this loop: the warm start as update left it
            self.ctrl.plan_from(state.sim_time, sc.cfg.control_period)
            evaluator: Evaluator = LocalEvaluator(self.backend, sc.layout, state0, env, bound.costs)
            best = BestSamples(evaluator, self.ctrl.discount) if self.on_step is not None else None
            res = self.ctrl.step(bound.alternatives, best or evaluator)
            self.ms.append((time.perf_counter() - t0) * 1e3)
            if best is not None and self.on_step is not None:
                self.on_step(StepRecord(state, tuple(sampled), res, best.best))
            command, shares = res.command, res.report.shares
        if not np.all(np.isfinite(command)):
            raise RuntimeError("controller produced a non-finite command")
        return command, shares
