"""The rollout worker: a stateless service that answers ``RolloutRequest`` queries.

A worker declares the queryable ``m3p2i/pool/<pool>/worker/<id>`` and then its
liveliness token ``@m3p2i/pool/<pool>/worker/<id>`` (so a pool never queries a
worker before it can answer). Per request it builds -- or takes from its cache,
keyed by the scenario spec -- the scenario bundle and a rollout backend, rolls
out the received controls ``(M, T, nu)`` from the received initial state,
scores each group with the cost its ``cost`` / ``cost_params`` name (through
``scenario.skills``) and replies ``RolloutResult`` with the ``(M, T)`` step
costs (+inf clipped to :data:`~m3p2i_aip.services.m3p2i.pool.WIRE_INF`) and the
compute time.

The bus runs the handler on the queryable's own worker thread, never on the
Zenoh callback thread, and answers every failure with an error reply: a payload
the codec refuses (random bytes, wrong types or version, NaN, oversize arrays)
is counted by the bus, a request that decodes but does not fit (unknown
scenario or cost, wrong shapes, gaps between groups, too many samples) is
counted here; an expired deadline is counted as ``expired`` and not computed.
The worker keeps serving in every case.

Run one with ``m3p2i serve worker --connect tcp/127.0.0.1:7447 --pool default --id w1``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ...core.m3p2i.controller import Group
from ...core.m3p2i.evaluate import LocalEvaluator
from ...core.m3p2i.rollout import RolloutBackend
from ...core.scenario import Scenario
from ...core.types import CostSpec, EnvState
from ...scenarios.registry import ScenarioLoadError, UnknownScenarioError, get_scenario
from ...schemas.keys import validate_name, worker_key, worker_liveliness
from ...schemas.messages import RolloutRequest, RolloutResult
from ..m3p2i.pool import costs_to_wire
from ..runtime.bus import Bus, RequestRefusedError, Subscription, Token
from ..runtime.service import Service

__all__ = ["RequestRejectedError", "WorkerNode", "build_scenario"]

_log = logging.getLogger("m3p2i.worker")


class RequestRejectedError(RequestRefusedError):
    """A decoded request that the worker cannot serve; the message says why."""


def build_scenario(spec: dict[str, Any]) -> Scenario:
    """A scenario bundle from its spec ``{"name": str, "config": {...} or absent}``.

    The config, if non-empty, is merged into the scenario's defaults and
    validated by its config model and by the bundle built from it (e.g.
    pick-place's ``sampling.fine_samples``). Raises :class:`RequestRejectedError`
    on any problem.
    """
    unknown = set(spec) - {"name", "config"}
    if unknown:
        raise RequestRejectedError(f"scenario spec: unknown keys {sorted(unknown)}")
    name = spec.get("name")
    if not isinstance(name, str):
        raise RequestRejectedError("scenario spec: 'name' must be a string")
    config = spec.get("config") or {}
    if not isinstance(config, dict):
        raise RequestRejectedError("scenario spec: 'config' must be an object")
    try:
        return get_scenario(name, config)
    except (UnknownScenarioError, ScenarioLoadError) as exc:
        raise RequestRejectedError(f"scenario spec: {exc}") from None
    except ValueError as exc:  # pydantic's ValidationError, or the bundle's own checks
        raise RequestRejectedError(f"scenario spec: invalid config: {exc}") from None


@dataclass
class _Entry:
    scenario: Scenario
    backend: RolloutBackend | None = None

    def backend_for(self, batch: int, threads: int) -> RolloutBackend:
        """A backend whose buffers hold ``batch`` samples (grown by powers of two)."""
        if self.backend is None or self.backend.max_batch < batch:
            if self.backend is not None:
                self.backend.close()
            size = 1 << max(batch - 1, 0).bit_length()
            ccfg = self.scenario.cfg.controller
            self.backend = RolloutBackend(
                self.scenario.rollout_model, ccfg.horizon, ccfg.dt, size, threads
            )
        return self.backend

    def close(self) -> None:
        if self.backend is not None:
            self.backend.close()
            self.backend = None


class WorkerNode(Service):
    """A rollout worker of pool ``pool`` with id ``worker_id``.

    Args:
        bus: the bus to serve on.
        robot: robot namespace of the service's own health and liveliness keys.
        service_id: service instance id; also the worker id unless ``worker_id`` is given.
        pool: pool name.
        worker_id: worker id in the pool.
        threads: rollout threads (1 for a worker process next to others).
        max_samples: largest M accepted in one request.
        max_steps: most physics steps one request may take (samples x horizon x
            substeps of the scenario it names; a config that asks for more, a
            horizon of 100000 or a timestep of 1e-5, is refused before anything is
            built), so that no request holds the worker for long.
        max_cached: scenario specs kept built (least recently used dropped).
        health_period, owns_bus: see :class:`~m3p2i_aip.services.runtime.Service`.
    """

    def __init__(
        self,
        bus: Bus,
        *,
        robot: str = "robot0",
        service_id: str = "0",
        pool: str = "default",
        worker_id: str | None = None,
        threads: int = 1,
        max_samples: int = 4096,
        max_steps: int = 200_000,
        max_cached: int = 4,
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus,
            "worker",
            robot=robot,
            # a worker is known by its worker id: the service id follows it by default
            service_id=worker_id if service_id == "0" and worker_id else service_id,
            health_period=health_period,
            owns_bus=owns_bus,
        )
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        if max_samples < 1:
            raise ValueError(f"max_samples must be >= 1, got {max_samples}")
        if max_cached < 1:
            raise ValueError(f"max_cached must be >= 1, got {max_cached}")
        self.pool = validate_name(pool, "pool")
        self.worker_id = validate_name(worker_id or service_id, "worker id")
        self.threads = threads
        self.max_samples = max_samples
        self.max_steps = max_steps
        self.max_cached = max_cached
        self.key = worker_key(self.pool, self.worker_id)
        self._cache: OrderedDict[str, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        self._queryable: Subscription | None = None
        self._pool_token: Token | None = None
        self.served = 0
        self.invalid = 0
        self.expired = 0
        self.compute_ms_total = 0.0

    # -- lifecycle ------------------------------------------------------------------
    def setup(self) -> None:
        """Declare the rollout queryable, then the pool liveliness token."""
        self._queryable = self.bus.queryable(
            self.key, RolloutRequest, RolloutResult, self.handle, queue_size=8
        )
        self._pool_token = self.bus.declare_token(worker_liveliness(self.pool, self.worker_id))
        self.log.info("serving %s with %d thread(s)", self.key, self.threads)

    def teardown(self) -> None:
        """Withdraw the token first (no new queries), then the queryable and backends."""
        if self._pool_token is not None:
            self._pool_token.close()
        if self._queryable is not None:
            self._queryable.close()
        with self._lock:
            for entry in self._cache.values():
                entry.close()
            self._cache.clear()

    # -- counters -------------------------------------------------------------------
    @property
    def rejected(self) -> int:
        """Requests refused: payloads the codec rejected plus decoded ones refused (invalid
        or past their deadline; the bus counts each :class:`RequestRejectedError`)."""
        return self.bus.stats.get(self.key).rejected

    def counters(self) -> dict[str, int]:
        """``served``, ``rejected`` (codec + invalid + expired), ``invalid``, ``expired``."""
        return {
            "served": self.served,
            "rejected": self.rejected,
            "invalid": self.invalid,
            "expired": self.expired,
        }

    # -- serving --------------------------------------------------------------------
    def _entry(self, spec: dict[str, Any]) -> _Entry:
        key = json.dumps(spec, sort_keys=True, separators=(",", ":"))
        with self._lock:
            entry = self._cache.get(key)
            if entry is not None:
                self._cache.move_to_end(key)
                return entry
        entry = _Entry(build_scenario(spec))
        with self._lock:
            self._cache[key] = entry
            while len(self._cache) > self.max_cached:
                _, old = self._cache.popitem(last=False)
                old.close()
        self.log.info("built scenario %s (%d cached)", spec.get("name"), len(self._cache))
        return entry

    def _validate(self, req: RolloutRequest, entry: _Entry) -> None:
        scenario = entry.scenario
        ccfg = scenario.cfg.controller
        model = scenario.rollout_model
        M, T, nu = req.controls.shape
        if M < 1 or M > self.max_samples:
            raise RequestRejectedError(f"controls: M={M} must be in [1, {self.max_samples}]")
        substeps = max(1, int(round(ccfg.dt / model.opt.timestep)))
        work = M * ccfg.horizon * substeps
        if work > self.max_steps:
            raise RequestRejectedError(
                f"work: {M} samples x {ccfg.horizon} steps x {substeps} substeps = {work} "
                f"physics steps, more than this worker's max_steps = {self.max_steps}"
            )
        if T != ccfg.horizon or nu != model.nu:
            raise RequestRejectedError(
                f"controls: shape {req.controls.shape} must be (M, {ccfg.horizon}, {model.nu})"
            )
        if not np.isfinite(req.controls).all():
            raise RequestRejectedError("controls: must be finite")
        nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        if req.initial_state.shape != (nstate,):
            raise RequestRejectedError(
                f"initial_state: shape {req.initial_state.shape} must be ({nstate},)"
            )
        covered = sum(g.stop - g.start for g in req.groups)
        if covered != M:
            raise RequestRejectedError(f"groups cover {covered} of the M={M} samples")

    def handle(self, req: RolloutRequest) -> RolloutResult:
        """Roll out and score one request -> ``RolloutResult`` (costs (M, T))."""
        t0 = time.perf_counter()
        if time.time() > req.deadline:
            self.expired += 1
            raise RequestRejectedError(f"request {req.request_id}: deadline already passed")
        try:
            entry = self._entry(req.scenario)
            self._validate(req, entry)
            specs = [CostSpec(g.cost, dict(g.cost_params)) for g in req.groups]
            try:
                bound = entry.scenario.skills(specs)
            except (KeyError, ValueError, TypeError) as exc:
                raise RequestRejectedError(f"groups: {exc}") from None
        except RequestRejectedError as exc:
            self.invalid += 1
            if self.log_limit.due("invalid", self.invalid) is not None:
                self.log.warning("rejected request (%d so far): %s", self.invalid, exc)
            raise
        groups = [
            Group(alt.key, g.start, g.stop)
            for alt, g in zip(bound.alternatives, req.groups, strict=True)
        ]
        controls = np.ascontiguousarray(req.controls, dtype=np.float64)
        backend = entry.backend_for(max(g.stop - g.start for g in groups), self.threads)
        env = EnvState(time=req.env_time, values=dict(req.env))
        evaluate = LocalEvaluator(
            backend, entry.scenario.layout, req.initial_state, env, bound.costs
        )
        costs = np.empty(controls.shape[:2])
        for g in groups:  # one group at a time: a request past its deadline is abandoned
            if time.time() > req.deadline:
                self.expired += 1
                raise RequestRejectedError(f"request {req.request_id}: deadline passed, abandoned")
            part = evaluate(controls[g.start : g.stop], [Group(g.key, 0, g.stop - g.start)])
            costs[g.start : g.stop] = part.costs
        compute_ms = (time.perf_counter() - t0) * 1e3
        self.served += 1
        self.compute_ms_total += compute_ms
        return RolloutResult(
            request_id=req.request_id,
            worker_id=self.worker_id,
            sim_time=req.sim_time,
            costs=costs_to_wire(costs),
            compute_ms=compute_ms,
        )
