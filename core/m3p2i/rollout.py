"""MuJoCo rollout backend: batches of open-loop rollouts on the backend's own threads.

The batch is split into ``chunks_per_thread`` chunks per thread (default 2); each of
``nthread`` threads (the caller's and ``nthread - 1`` kept for the life of the
backend) takes the next chunk, rolls it out with ``mujoco.rollout`` on itself (a
``Rollout(nthread=0)`` and an MjData of its own, the GIL released) and then hands it
to the caller's ``on_chunk`` on the same thread: that is where the evaluator costs it,
while the other threads still roll theirs out (costs overlap the rollouts, and are
computed in parallel when the cost functions release the GIL, as compiled ones do).
Each sample's rollout is independent of the chunk and thread it runs on (MuJoCo resets
every rollout from its initial state), so the results are too. Preallocated output
buffers are kept for the life of the backend. The rollout model is the controller's
own (coarser than the world's).

If the rollout model's timestep is finer than the control step ``dt``, each
control is held for ``substeps = dt / timestep`` physics steps and the state
is read at the end of each control step.

Two chunks per thread rather than one keep a chunk of slack for a thread that
finishes early; on this project's 2-core machine 400 push-pull rollouts on 2 threads
took 1.07 to 1.10 x the single-thread time / 2 with 20 chunks and 1.02 to 1.05 x with 4
(every chunk is a hand-off to a thread), measured with MuJoCo's own thread pool.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from mujoco import rollout as mj_rollout

from ..types import SensorLayout
from .config import ControllerConfig
from .mjlog import route_mujoco_warnings

Array = npt.NDArray[np.float64]

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def state_slices(model: mujoco.MjModel, spec: int = int(_SPEC)) -> dict[str, slice]:
    """Where each component (time, qpos, qvel, act, ...) sits in a state vector of ``spec``."""
    out: dict[str, slice] = {}
    start = 0
    for member in mujoco.mjtState.__members__.values():
        bit = int(member)
        if bit == 0 or bit & (bit - 1) or not spec & bit:
            continue
        size = mujoco.mj_stateSize(model, bit)
        name = member.name.removeprefix("mjSTATE_").lower()
        out[name] = slice(start, start + size)
        start += size
    return out


def sensor_layout(model: mujoco.MjModel) -> SensorLayout:
    """Named slices of ``model``'s sensordata, one per sensor."""
    slices: dict[str, slice] = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        slices[model.sensor(i).name] = slice(adr, adr + dim)
    return SensorLayout(slices=slices)


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> Array:
    """The full physics state of ``data``: (nstate,)."""
    state = np.empty(mujoco.mj_stateSize(model, _SPEC))
    mujoco.mj_getState(model, data, state, _SPEC)
    return state


def state_from(
    model: mujoco.MjModel, data: mujoco.MjData, qpos: Array, qvel: Array, time: float
) -> Array:
    """The full physics state (nstate,) of ``model`` at qpos (nq,), qvel (nv,), sim time (s).

    ``data`` is scratch space (overwritten); activations are zeroed.
    """
    data.qpos[:] = qpos
    data.qvel[:] = qvel
    data.time = time
    data.act[:] = 0
    return get_state(model, data)


@dataclass
class RolloutOutput:
    """qpos (M, T, nq), qvel (M, T, nv), sensor (M, T, nsensor) after each control
    step; diverged (M,) True where the simulation blew up (time stopped or NaN)."""

    qpos: Array
    qvel: Array
    sensor: Array
    diverged: npt.NDArray[np.bool_]

    def part(self, start: int, stop: int) -> RolloutOutput:
        """Samples [start, stop) (views)."""
        sl = slice(start, stop)
        return RolloutOutput(self.qpos[sl], self.qvel[sl], self.sensor[sl], self.diverged[sl])


#: Called on the thread that rolled out samples [start, stop) with their output, right
#: after their rollout: ``on_chunk(start, stop, output)``.
ChunkFn = Callable[[int, int, RolloutOutput], None]


class RolloutBackend:
    """Runs (M, T, nu) control batches from one initial state, M <= max_batch."""

    def __init__(
        self,
        model: mujoco.MjModel,
        horizon: int,
        dt: float,
        max_batch: int,
        nthread: int | None = None,
        chunks_per_thread: int = 2,
    ) -> None:
        if chunks_per_thread < 1:
            raise ValueError("chunks_per_thread must be >= 1")
        route_mujoco_warnings()  # diverged samples warn from every thread; see mjlog
        if nthread is None:
            nthread = os.cpu_count() or 1
        if nthread < 1:
            raise ValueError("nthread must be >= 1")
        ratio = dt / model.opt.timestep
        self.substeps = int(round(ratio))
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6:
            raise ValueError(
                f"control dt {dt} must be a whole multiple of the rollout timestep "
                f"{model.opt.timestep}"
            )
        self.model = model
        self.horizon = horizon
        self.dt = dt
        self.max_batch = max_batch
        self.nthread = nthread
        self.chunks_per_thread = chunks_per_thread
        self.nstate = mujoco.mj_stateSize(model, _SPEC)
        self.slices = state_slices(model)
        self._datas = [mujoco.MjData(model) for _ in range(nthread)]
        self._models = [model] * max_batch
        self._runners = [mj_rollout.Rollout(nthread=0) for _ in range(nthread)]
        self._helpers = (
            ThreadPoolExecutor(max_workers=nthread - 1, thread_name_prefix="rollout")
            if nthread > 1
            else None
        )
        nstep = horizon * self.substeps
        self._nstep = nstep
        self._state = np.zeros((max_batch, nstep, self.nstate))
        self._sensor = np.zeros((max_batch, nstep, model.nsensordata))
        self._ctrl = np.zeros((max_batch, nstep, model.nu))
        self._init = np.zeros((max_batch, self.nstate))

    @classmethod
    def for_controller(
        cls,
        model: mujoco.MjModel,
        ccfg: ControllerConfig,
        alternatives: int = 2,
        nthread: int | None = None,
    ) -> RolloutBackend:
        """A backend sized for ``ccfg``: its horizon and step, and batches of up to
        ``alternatives`` x ``samples_per_alternative`` rollouts."""
        return cls(
            model, ccfg.horizon, ccfg.dt, alternatives * ccfg.samples_per_alternative, nthread
        )

    def close(self) -> None:
        """Stop the threads."""
        if self._helpers is not None:
            self._helpers.shutdown(wait=True)
        for runner in self._runners:
            runner.close()

    def __enter__(self) -> RolloutBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, state0: Array, controls: Array, on_chunk: ChunkFn | None = None) -> RolloutOutput:
        """Roll out ``controls`` (M, T, nu) from ``state0`` (nstate,); ``on_chunk`` sees
        each chunk on the thread that rolled it out, right after (its exceptions are
        raised here, after every chunk is done). ``diverged`` is set once all are done:
        a chunk's part of it is not known to ``on_chunk``."""
        M, T, nu = controls.shape
        if T != self.horizon or nu != self.model.nu:
            raise ValueError(
                f"controls must be (M, {self.horizon}, {self.model.nu}), got {controls.shape}"
            )
        if M > self.max_batch:
            raise ValueError(f"batch {M} exceeds max_batch {self.max_batch}")
        if state0.shape != (self.nstate,):
            raise ValueError(f"state0 must be ({self.nstate},), got {state0.shape}")
        init = self._init[:M]
        init[:] = state0
        ctrl = self._ctrl[:M]
        if self.substeps == 1:
            ctrl[:] = controls
        else:
            ctrl[:] = np.repeat(controls, self.substeps, axis=1)
        state = self._state[:M]
        sensor = self._sensor[:M]
        s = self.substeps
        st = state[:, s - 1 :: s]
        out = RolloutOutput(
            qpos=st[:, :, self.slices["qpos"]],
            qvel=st[:, :, self.slices["qvel"]],
            sensor=sensor[:, s - 1 :: s],
            diverged=np.zeros(M, dtype=bool),
        )
        size = max(1, math.ceil(M / (self.nthread * self.chunks_per_thread)))
        chunks = iter([(a, min(a + size, M)) for a in range(0, M, size)])
        lock = threading.Lock()

        def work(i: int) -> None:
            runner, data = self._runners[i], self._datas[i]
            while True:
                with lock:
                    chunk = next(chunks, None)
                if chunk is None:
                    return
                a, b = chunk
                runner.rollout(
                    self._models[a:b], [data], init[a:b], ctrl[a:b],
                    state=state[a:b], sensordata=sensor[a:b], nstep=self._nstep,
                    skip_checks=True,
                )  # fmt: skip
                if on_chunk is not None:
                    on_chunk(a, b, out.part(a, b))

        helpers = []
        if self._helpers is not None:
            helpers = [self._helpers.submit(work, i) for i in range(1, self.nthread)]
        error: BaseException | None = None
        try:
            work(0)
        except BaseException as exc:  # the helpers' chunks must end before raising
            error = exc
        for h in helpers:
            error = error or h.exception()
        if error is not None:
            raise error
        times = st[:, :, self.slices["time"].start]
        expected = state0[self.slices["time"].start] + self.dt * np.arange(1, T + 1)
        diverged = np.any(np.abs(times - expected) > 0.5 * self.model.opt.timestep, axis=1)
        diverged |= ~np.isfinite(out.qpos).all(axis=(1, 2)) | ~np.isfinite(out.qvel).all(
            axis=(1, 2)
        )
        out.diverged[:] = diverged
        return out


def advance_state(
    model: mujoco.MjModel, data: mujoco.MjData, state: Array, ctrl: Array, duration: float
) -> Array:
    """``state`` (nstate,) simulated ``duration`` s ahead under the constant control
    ``ctrl`` (nu,): whole steps of ``model`` on ``data`` (scratch space, overwritten),
    then one step of the remainder. ``model`` must be private to the caller: its
    timestep is changed for that last step (and restored). ``state`` itself for
    ``duration <= 0``."""
    if duration <= 0:
        return state
    ts = float(model.opt.timestep)
    whole = int(duration / ts + 1e-9)
    rest = duration - whole * ts
    mujoco.mj_setState(model, data, state, _SPEC)
    data.ctrl[:] = ctrl
    for _ in range(whole):
        mujoco.mj_step(model, data)
    if rest > 1e-9:
        model.opt.timestep = rest
        try:
            mujoco.mj_step(model, data)
        finally:
            model.opt.timestep = ts
    return get_state(model, data)
