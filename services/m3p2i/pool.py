"""A worker pool as an ``Evaluator``: local rollout threads plus remote workers.

Each iteration's M samples are split into contiguous slices, one per
participant (the local backend and every live, non-benched remote worker),
in proportion to each participant's measured capacity (samples per ms of
wall time, exponentially averaged). Remote slices go out first as
``RolloutRequest`` queries on ``m3p2i/pool/<pool>/worker/<id>``; the local
slice is computed meanwhile on the calling thread; then the replies are
collected until the iteration's deadline and never beyond it.

A missing, failed or late reply is redone locally when the local backend's
measured capacity says it fits before the deadline, else its samples get
+inf cost (they take no weight in the update). A worker that misses its
reply loses capacity share (its estimate is multiplied by
``timeout_penalty``); after ``max_consecutive_timeouts`` misses in a row it is
benched for ``retry_after_s`` seconds and then probed again with a small slice.

Workers appear and vanish by their liveliness tokens
``@m3p2i/pool/<pool>/worker/<id>``. On the wire, costs are finite: workers clip
+inf (diverged rollouts) to :data:`WIRE_INF`, and the pool maps values at or
above it back to +inf.

This module uses the bus interface only (no Zenoh import): it works the same
over a ``MemoryBus`` in tests and a ``ZenohBus`` in deployment.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
import uuid
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from typing import Any, Final

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.m3p2i.controller import Evaluation, Group
from ...core.m3p2i.evaluate import LocalEvaluator
from ...core.m3p2i.rollout import RolloutBackend
from ...core.types import Array, CostFn, CostSpec, EnvState, SensorLayout
from ...schemas.keys import pool_liveliness, validate_name, worker_key
from ...schemas.messages import RolloutGroup, RolloutRequest, RolloutResult
from ..runtime.bus import Bus, PendingReplies, Reply, Subscription

__all__ = [
    "LOCAL",
    "WIRE_INF",
    "ParticipantStats",
    "PoolConfig",
    "WorkerPool",
    "costs_from_wire",
    "costs_to_wire",
    "rebase_groups",
    "split_samples",
]

log = logging.getLogger("m3p2i.pool")

#: Name of the local participant in the pool's statistics.
LOCAL: Final[str] = "local"
#: Finite stand-in for +inf costs on the wire (RolloutResult costs must be finite).
WIRE_INF: Final[float] = 1e30


def costs_to_wire(costs: Array) -> Array:
    """(M, T) costs with +inf / NaN -> :data:`WIRE_INF`, values clipped to it."""
    out = np.where(np.isfinite(costs), costs, WIRE_INF)
    return np.minimum(out, WIRE_INF)


def costs_from_wire(costs: Array) -> Array:
    """(M, T) wire costs -> costs with values >= :data:`WIRE_INF` (or non-finite) as +inf."""
    out = np.asarray(costs, dtype=np.float64).copy()
    out[~np.isfinite(out) | (out >= WIRE_INF)] = np.inf
    return out


#: Misses in a row (iterations with a remote slice missing) counted as a long streak past
#: this many (``pool.long_streak_misses``).
LONG_STREAK: Final[int] = 2


class PoolConfig(BaseModel):
    """Settings of a :class:`WorkerPool`.

    Attributes:
        pool: pool name; workers are found under ``@m3p2i/pool/<pool>/worker/*``.
        use_remote: send slices to remote workers (off: local only).
        local_threads: threads of the local rollout backend; 0 means no local
            participant (every sample remote; missing replies are dropped).
        deadline_s: per-iteration deadline, s of wall time from the call
            (e.g. 0.8 x the control period).
        capacity_alpha: weight of the newest measurement in the exponential
            average of a participant's capacity (samples/ms).
        initial_capacity: capacity assumed for a participant never measured
            (the mean of the measured ones is used when there are any), samples/ms.
        min_remote_samples: smallest slice worth a remote round trip; smaller
            shares go to the local backend (when there is one).
        probe_samples: slice size sent to a benched worker that is retried.
        timeout_penalty: factor applied to a worker's capacity per missed reply.
        max_consecutive_timeouts: misses in a row after which a worker is benched.
        retry_after_s: seconds a benched worker sits out before a probe.
        redo_locally: recompute a missing slice locally when it fits before the deadline.
        max_workers: most remote workers used in one iteration (fastest first).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    pool: str = "default"
    use_remote: bool = True
    local_threads: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=0)
    deadline_s: float = Field(default=0.032, gt=0)
    capacity_alpha: float = Field(default=0.3, gt=0, le=1)
    initial_capacity: float = Field(default=5.0, gt=0)
    min_remote_samples: int = Field(default=16, ge=1)
    probe_samples: int = Field(default=16, ge=1)
    timeout_penalty: float = Field(default=0.5, gt=0, le=1)
    max_consecutive_timeouts: int = Field(default=3, ge=1)
    retry_after_s: float = Field(default=2.0, ge=0)
    redo_locally: bool = True
    max_workers: int = Field(default=64, ge=1)

    def model_post_init(self, __context: Any) -> None:
        validate_name(self.pool, "pool")


@dataclass
class ParticipantStats:
    """Running figures of one participant (the local backend or one worker).

    capacity: exponentially averaged samples per ms of wall time (None until
    measured); samples: slice size of the latest iteration; latency_ms: wall
    time of its latest slice (round trip for a worker), ms; compute_ms: the
    worker's own compute time of its latest slice; timeouts: total misses;
    consecutive_timeouts: misses in a row; benched_until: monotonic time
    until which a worker sits out; total_samples: samples it evaluated in all.
    """

    capacity: float | None = None
    samples: int = 0
    latency_ms: float = 0.0
    compute_ms: float = 0.0
    timeouts: int = 0
    consecutive_timeouts: int = 0
    benched_until: float = 0.0
    total_samples: int = 0

    def observe(self, samples: int, elapsed_ms: float, alpha: float) -> None:
        """Fold one measured slice into the capacity average."""
        rate = samples / max(elapsed_ms, 1e-3)
        self.capacity = (
            rate if self.capacity is None else (1 - alpha) * self.capacity + alpha * rate
        )
        self.latency_ms = elapsed_ms
        self.total_samples += samples


def split_samples(total: int, capacities: Sequence[float]) -> list[int]:
    """Split ``total`` samples in proportion to ``capacities`` (largest remainder).

    Returns one non-negative count per capacity, summing to ``total``.
    """
    if not capacities:
        return []
    caps = np.maximum(np.asarray(capacities, dtype=np.float64), 0.0)
    if caps.sum() <= 0:
        caps = np.ones_like(caps)
    exact = total * caps / caps.sum()
    counts = np.floor(exact).astype(int)
    rest = total - int(counts.sum())
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[:rest]] += 1
    return [int(c) for c in counts]


def rebase_groups(groups: Sequence[Group], start: int, stop: int) -> list[Group]:
    """The parts of ``groups`` inside samples [start, stop), re-based to start at 0."""
    out: list[Group] = []
    for g in groups:
        a, b = max(g.start, start), min(g.stop, stop)
        if a < b:
            out.append(Group(g.key, a - start, b - start))
    return out


@dataclass
class _Context:
    state0: Array
    env: EnvState
    costs: Mapping[str, CostFn]
    specs: Mapping[str, CostSpec]
    scenario: dict[str, Any]


@dataclass
class _Slice:
    who: str
    start: int
    stop: int
    sent_at: float = 0.0
    pending: PendingReplies[RolloutResult] | None = None
    arrival: Future[float] | None = None
    request_id: str = ""


class WorkerPool:
    """An ``Evaluator`` over local threads and remote rollout workers.

    Bind the iteration's problem with :meth:`bind`, then call the pool like a
    :class:`~.evaluate.LocalEvaluator`: ``pool(controls (M, T, nu), groups) ->
    Evaluation(costs (M, T), rollout_s, cost_s)``.

    Args:
        bus: the bus remote workers answer on (``None``: local only).
        model: the rollout model for the local backend.
        layout: the rollout model's sensor layout.
        horizon: T steps; dt: seconds per control step.
        config: pool settings.
    """

    def __init__(
        self,
        bus: Bus | None,
        model: mujoco.MjModel,
        layout: SensorLayout,
        horizon: int,
        dt: float,
        config: PoolConfig | None = None,
    ) -> None:
        self.cfg = config or PoolConfig()
        self.bus = bus
        self.model = model
        self.layout = layout
        self.horizon = horizon
        self.dt = dt
        self._backend: RolloutBackend | None = None
        self._ctx: _Context | None = None
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._stats: dict[str, ParticipantStats] = {}
        if self.cfg.local_threads > 0:
            self._stats[LOCAL] = ParticipantStats()
        self._ids = itertools.count()
        self._prefix = uuid.uuid4().hex[:8]
        self._waiters = ThreadPoolExecutor(
            max_workers=self.cfg.max_workers + 1, thread_name_prefix="pool-wait"
        )
        self._live_sub: Subscription | None = None
        self.iterations = 0
        self.dropped_samples = 0
        self.redone_samples = 0
        self.last_dropped = 0
        self.last_redone = 0
        self.last_eval_ms = 0.0
        # collections that waited for replies more than 1 ms past the deadline (a local
        # slice that itself ends past it is an overrun, not a wait)
        self.late_waits = 0
        self.max_late_ms = 0.0  # the longest wait past the deadline, ms
        self.overruns = 0  # collections that began past the deadline (local work too slow)
        self.miss_streak = 0  # iterations in a row with a remote slice missing
        self.max_miss_streak = 0
        self.long_streak_misses = 0  # iterations past LONG_STREAK misses in a row
        if bus is not None and self.cfg.use_remote:
            self._live_sub = bus.subscribe_liveliness(
                pool_liveliness(self.cfg.pool), self._on_liveliness, history=True
            )

    # -- discovery ------------------------------------------------------------------
    def _on_liveliness(self, key: str, alive: bool) -> None:
        wid = key.rsplit("/", 1)[-1]
        with self._lock:
            if alive:
                if wid not in self._alive:
                    log.info("pool %s: worker %s joined", self.cfg.pool, wid)
                self._alive.add(wid)
                self._stats.setdefault(wid, ParticipantStats())
            elif wid in self._alive:
                log.info("pool %s: worker %s left", self.cfg.pool, wid)
                self._alive.discard(wid)

    @property
    def workers(self) -> list[str]:
        """Ids of the live remote workers, sorted."""
        with self._lock:
            return sorted(self._alive)

    def wait_for_workers(self, n: int, timeout: float = 5.0) -> bool:
        """Wait until at least ``n`` remote workers are live; ``False`` on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.workers) >= n:
                return True
            time.sleep(0.01)
        return len(self.workers) >= n

    # -- problem binding ------------------------------------------------------------
    def bind(
        self,
        state0: Array,
        env: EnvState,
        costs: Mapping[str, CostFn],
        specs: Mapping[str, CostSpec],
        scenario: Mapping[str, Any],
    ) -> WorkerPool:
        """Set this iteration's problem; returns the pool (the evaluator).

        Args:
            state0: (nstate,) rollout-model state to roll out from.
            env: sim time and named arrays the costs need.
            costs: alternative key -> CostFn, for the local backend.
            specs: alternative key -> CostSpec, sent to remote workers.
            scenario: scenario spec ``{"name": ..., "config": {...}}`` workers build from.
        """
        missing = set(costs) - set(specs)
        if missing:
            raise ValueError(f"no CostSpec for alternatives {sorted(missing)}")
        self._ctx = _Context(
            np.asarray(state0, dtype=np.float64), env, costs, specs, dict(scenario)
        )
        return self

    def _local_backend(self, batch: int) -> RolloutBackend:
        if self._backend is None or self._backend.max_batch < batch:
            if self._backend is not None:
                self._backend.close()
            self._backend = RolloutBackend(
                self.model, self.horizon, self.dt, batch, self.cfg.local_threads
            )
        return self._backend

    # -- planning the split ---------------------------------------------------------
    def _prior(self) -> float:
        known = [s.capacity for s in self._stats.values() if s.capacity is not None]
        return float(np.mean(known)) if known else self.cfg.initial_capacity

    def _plan(self, total: int, now: float) -> list[tuple[str, int]]:
        """(participant, samples) pairs, local first, summing to ``total``.

        Empty when there is no participant at all (no local threads and no
        usable worker): then every sample is dropped.
        """
        cfg = self.cfg
        local = cfg.local_threads > 0
        with self._lock:
            prior = self._prior()
            regular: list[tuple[str, float]] = []
            probes: list[str] = []
            if cfg.use_remote and self.bus is not None:
                for wid in sorted(self._alive):
                    st = self._stats[wid]
                    if st.benched_until > now:
                        continue
                    if st.consecutive_timeouts >= cfg.max_consecutive_timeouts:
                        probes.append(wid)  # back from the bench: a small probe slice
                    else:
                        regular.append((wid, st.capacity if st.capacity is not None else prior))
            regular.sort(key=lambda wc: -wc[1])
            regular = regular[: cfg.max_workers]
            local_cap = self._stats[LOCAL].capacity if local else None
        names = [w for w, _ in regular]
        caps = [c for _, c in regular]
        if local:
            names.insert(0, LOCAL)
            caps.insert(0, local_cap if local_cap is not None else prior)
        if not names:
            names, caps, probes = probes, [1.0] * len(probes), []
        probe_plan: list[tuple[str, int]] = []
        budget = total
        for wid in probes:
            n = min(cfg.probe_samples, budget - 1)
            if n > 0:
                probe_plan.append((wid, n))
                budget -= n
        counts = split_samples(budget, caps)
        if local:
            for i in range(1, len(counts)):
                if counts[i] < cfg.min_remote_samples:
                    counts[0] += counts[i]
                    counts[i] = 0
        return [(n, c) for n, c in zip(names, counts, strict=True) if c > 0] + probe_plan

    # -- evaluation -----------------------------------------------------------------
    def __call__(self, controls: Array, groups: Sequence[Group]) -> Evaluation:
        """Evaluate ``controls`` (M, T, nu) split over the pool -> step costs (M, T).

        ``rollout_s`` is the wall time of the whole evaluation minus the local
        cost time (it includes waiting for remote replies); ``cost_s`` is the
        time the local backend spent on costs.
        """
        if self._ctx is None:
            raise RuntimeError("WorkerPool.bind() must be called before evaluating")
        ctx = self._ctx
        t0 = time.perf_counter()
        wall0 = time.time()
        deadline = t0 + self.cfg.deadline_s
        M = controls.shape[0]
        costs = np.full(controls.shape[:2], np.inf)
        plan = self._plan(M, time.monotonic())
        slices: list[_Slice] = []
        start = 0
        for who, n in plan:
            slices.append(_Slice(who, start, start + n))
            start += n
        remote = [s for s in slices if s.who != LOCAL]
        for s in remote:
            self._send(s, controls, groups, ctx, wall0 + self.cfg.deadline_s, deadline)
        cost_s = 0.0
        rollout_s = 0.0
        for s in slices:
            if s.who == LOCAL:
                r, c = self._run_local(s.start, s.stop, controls, groups, ctx, costs)
                rollout_s += r
                cost_s += c
                self._record_local(s.stop - s.start, (r + c) * 1e3)
        missing = self._collect(remote, costs, deadline)
        dropped, redone = M - start, 0  # no participant at all: everything dropped
        for s in missing:
            n = s.stop - s.start
            if self._fits_locally(n, deadline):
                r, c = self._run_local(s.start, s.stop, controls, groups, ctx, costs)
                rollout_s += r
                cost_s += c
                self._record_local(n, (r + c) * 1e3)
                redone += n
            else:
                costs[s.start : s.stop] = np.inf
                dropped += n
        with self._lock:
            for s in slices:
                self._stats[s.who].samples = s.stop - s.start
            for wid in self._stats:
                if wid not in {s.who for s in slices}:
                    self._stats[wid].samples = 0
            self.iterations += 1
            self.dropped_samples += dropped
            self.redone_samples += redone
            self.last_dropped = dropped
            self.last_redone = redone
        elapsed = time.perf_counter() - t0
        self.last_eval_ms = elapsed * 1e3
        if dropped:
            log.debug("pool %s: dropped %d of %d samples", self.cfg.pool, dropped, M)
        return Evaluation(costs=costs, rollout_s=max(elapsed - cost_s, 0.0), cost_s=cost_s)

    def _fits_locally(self, n: int, deadline: float) -> bool:
        ms = self._local_ms(n)
        return ms is not None and time.perf_counter() + ms * 1e-3 <= deadline

    def _record_local(self, n: int, ms: float) -> None:
        with self._lock:
            self._stats[LOCAL].observe(n, ms, self.cfg.capacity_alpha)

    def _run_local(
        self,
        start: int,
        stop: int,
        controls: Array,
        groups: Sequence[Group],
        ctx: _Context,
        out: Array,
    ) -> tuple[float, float]:
        backend = self._local_backend(controls.shape[0])
        ev = LocalEvaluator(backend, self.layout, ctx.state0, ctx.env, ctx.costs)(
            controls[start:stop], rebase_groups(groups, start, stop)
        )
        out[start:stop] = ev.costs
        return ev.rollout_s, ev.cost_s

    def _send(
        self,
        s: _Slice,
        controls: Array,
        groups: Sequence[Group],
        ctx: _Context,
        wall_deadline: float,
        deadline: float,
    ) -> None:
        assert self.bus is not None
        s.request_id = f"{self._prefix}-{next(self._ids)}"
        rgroups = []
        for g in rebase_groups(groups, s.start, s.stop):
            spec = ctx.specs[g.key]
            rgroups.append(
                RolloutGroup(
                    key=g.key,
                    cost=spec.action,
                    cost_params=dict(spec.params),
                    start=g.start,
                    stop=g.stop,
                )
            )
        request = RolloutRequest(
            request_id=s.request_id,
            sim_time=max(ctx.env.time, 0.0),
            scenario=ctx.scenario,
            initial_state=ctx.state0,
            controls=np.ascontiguousarray(controls[s.start : s.stop], dtype=np.float64),
            groups=rgroups,
            env={k: np.asarray(v, dtype=np.float64) for k, v in ctx.env.values.items()},
            env_time=max(ctx.env.time, 0.0),
            deadline=wall_deadline,
        )
        s.sent_at = time.perf_counter()
        timeout = max(deadline - s.sent_at, 1e-3)
        try:
            s.pending = self.bus.get_async(
                worker_key(self.cfg.pool, s.who), request, RolloutResult, timeout=timeout
            )
        except Exception:
            log.exception("pool %s: sending to worker %s failed", self.cfg.pool, s.who)
            s.pending = None
            return
        pending = s.pending
        remaining = timeout

        def wait_arrival() -> float:
            pending.wait(remaining)
            return time.perf_counter()

        s.arrival = self._waiters.submit(wait_arrival)

    def _local_ms(self, n: int) -> float | None:
        """Predicted local wall time for ``n`` samples, ms (None: no local redo possible)."""
        if self.cfg.local_threads <= 0 or not self.cfg.redo_locally:
            return None
        with self._lock:
            cap = self._stats[LOCAL].capacity
        return None if cap is None else n / cap

    def _collect(self, remote: Sequence[_Slice], costs: Array, deadline: float) -> list[_Slice]:
        """Read the replies; return the slices still missing at the cut-off.

        The pool waits until ``deadline`` minus the predicted local time to
        redo what is still outstanding (so a redo can finish in time); when
        even that does not fit it waits until ``deadline`` and drops.
        """
        entered = time.perf_counter()
        gone: set[str] = set()
        missing = [s for s in remote if s.arrival is None]
        waiting: dict[Future[float], _Slice] = {
            s.arrival: s for s in remote if s.arrival is not None
        }

        def cutoff_for(outstanding: int) -> float:
            ms = self._local_ms(outstanding)
            # margin: the prediction is an average, and the redo must still fit
            return deadline if ms is None else deadline - (1.25 * ms + 1.0) * 1e-3

        first = cutoff_for(sum(s.stop - s.start for s in (*missing, *waiting.values())))
        cutoff = first if first > time.perf_counter() else deadline
        waited = entered  # when the last wait for replies ended
        while waiting:
            outstanding = sum(s.stop - s.start for s in (*missing, *waiting.values()))
            cutoff = max(cutoff, cutoff_for(outstanding))
            remaining = cutoff - time.perf_counter()
            if remaining <= 0:
                break
            done, _ = wait_futures(list(waiting), timeout=remaining, return_when=FIRST_COMPLETED)
            waited = time.perf_counter()
            for fut in done:
                s = waiting.pop(fut)
                assert s.pending is not None
                arrived = fut.result() if fut.exception() is None else time.perf_counter()
                replies = s.pending.replies(timeout=0.0)
                if not replies:  # ended without any reply: no queryable of it is left
                    gone.add(s.who)
                if not self._accept(s, replies, costs, arrived):
                    missing.append(s)
        missing.extend(waiting.values())
        for s in missing:
            self._record_timeout(s.who, gone=s.who in gone)
        # the wait itself, not the bookkeeping after it (taking in what came, benching)
        late_ms = (waited - max(deadline, entered)) * 1e3
        with self._lock:
            if late_ms > 1.0:
                self.late_waits += 1
            if remote and entered > deadline:
                self.overruns += 1
            self.max_late_ms = max(self.max_late_ms, late_ms)
            self.miss_streak = self.miss_streak + 1 if missing else 0
            if remote:
                self.max_miss_streak = max(self.max_miss_streak, self.miss_streak)
                if self.miss_streak > LONG_STREAK:
                    self.long_streak_misses += 1
        missing.sort(key=lambda s: s.start)
        return missing

    def _accept(
        self,
        s: _Slice,
        replies: Sequence[Reply[RolloutResult]],
        costs: Array,
        arrived: float,
    ) -> bool:
        n = s.stop - s.start
        for reply in replies:
            value = reply.value
            if value is None:
                log.debug("pool %s: worker %s: %s", self.cfg.pool, s.who, reply.error)
                continue
            if value.request_id != s.request_id or value.costs.shape != (n, self.horizon):
                log.warning(
                    "pool %s: worker %s answered %s with costs %s, expected %s for %s",
                    self.cfg.pool,
                    s.who,
                    value.request_id,
                    value.costs.shape,
                    (n, self.horizon),
                    s.request_id,
                )
                continue
            costs[s.start : s.stop] = costs_from_wire(value.costs)
            with self._lock:
                st = self._stats[s.who]
                st.observe(n, (arrived - s.sent_at) * 1e3, self.cfg.capacity_alpha)
                st.compute_ms = value.compute_ms
                st.consecutive_timeouts = 0
                st.benched_until = 0.0
            return True
        return False

    def _record_timeout(self, wid: str, *, gone: bool = False) -> None:
        """A missed reply of ``wid``; ``gone``: its query ended with no reply at all (no
        queryable left: the worker died before its liveliness token went), so it is
        benched at once instead of after ``max_consecutive_timeouts``."""
        cfg = self.cfg
        with self._lock:
            st = self._stats.setdefault(wid, ParticipantStats())
            st.timeouts += 1
            st.consecutive_timeouts += 1
            if gone:
                st.consecutive_timeouts = max(st.consecutive_timeouts, cfg.max_consecutive_timeouts)
            if st.capacity is not None:
                st.capacity *= cfg.timeout_penalty
            else:
                st.capacity = self._prior() * cfg.timeout_penalty
            if st.consecutive_timeouts >= cfg.max_consecutive_timeouts:
                st.benched_until = time.monotonic() + cfg.retry_after_s
                log.warning(
                    "pool %s: worker %s missed %d replies in a row, benched for %.1f s",
                    cfg.pool,
                    wid,
                    st.consecutive_timeouts,
                    cfg.retry_after_s,
                )

    # -- statistics -----------------------------------------------------------------
    def participant_stats(self) -> dict[str, ParticipantStats]:
        """A copy of every participant's figures, by name (``local`` or worker id)."""
        with self._lock:
            return {k: ParticipantStats(**vars(v)) for k, v in self._stats.items()}

    def timings_ms(self) -> dict[str, float]:
        """Flat figures for ``ControllerState.timings_ms``.

        ``pool.eval`` (ms of the latest evaluation), ``pool.dropped`` /
        ``pool.redone`` (samples of the latest iteration), ``pool.workers``
        (live remote workers), ``pool.late_waits`` (collections whose wait for
        replies ended more than 1 ms past the deadline; taking in the replies and
        benching a worker after it are not waiting), ``pool.max_late_ms`` (the
        longest such wait), ``pool.overruns`` (collections that began past the deadline: the
        local slice took longer), ``pool.max_miss_streak`` (most iterations in a row
        with a remote slice missing), ``pool.long_streak_misses`` (iterations that were
        the third or later of such a streak), and per participant ``pool.<id>.samples``,
        ``.latency`` (ms), ``.capacity`` (samples/ms), ``.timeouts`` (total).
        """
        out: dict[str, float] = {
            "pool.eval": round(self.last_eval_ms, 3),
            "pool.dropped": float(self.last_dropped),
            "pool.redone": float(self.last_redone),
        }
        with self._lock:
            out["pool.late_waits"] = float(self.late_waits)
            out["pool.max_late_ms"] = round(max(self.max_late_ms, 0.0), 3)
            out["pool.max_miss_streak"] = float(self.max_miss_streak)
            out["pool.long_streak_misses"] = float(self.long_streak_misses)
            out["pool.overruns"] = float(self.overruns)
            out["pool.workers"] = float(len(self._alive))
            for name, st in self._stats.items():
                out[f"pool.{name}.samples"] = float(st.samples)
                out[f"pool.{name}.latency"] = round(st.latency_ms, 3)
                out[f"pool.{name}.capacity"] = round(st.capacity or 0.0, 3)
                out[f"pool.{name}.timeouts"] = float(st.timeouts)
        return out

    def close(self) -> None:
        """Stop the liveliness subscription, the reply waiters and the local backend."""
        if self._live_sub is not None:
            self._live_sub.close()
            self._live_sub = None
        self._waiters.shutdown(wait=False, cancel_futures=True)
        if self._backend is not None:
            self._backend.close()
            self._backend = None

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
