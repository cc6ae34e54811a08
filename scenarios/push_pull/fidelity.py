"""How well a rollout model predicts the world model, on the controller's own samples.

For each state: the controller (multi: push and pull) is warmed up for a few
iterations on the scenario's rollout model, one batch of its samples is taken
(every ``stride``-th of the N K), and those control sequences are rolled out
in the world model (its fine timestep, the control held over the substeps)
and in each candidate rollout model (MJCF text). Reported per state and
candidate: the final box and robot position errors against the world (m,
mean and 90th percentile over the samples) and the Spearman rank correlation
of the discounted costs computed on both (the importance weights depend only
on the ranking and the gaps of the costs). Used to choose the rollout model
(docs/architecture.md); run it with ``python -m m3p2i_aip.scenarios.push_pull.fidelity``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.stats import spearmanr

from ...core.m3p2i.controller import M3P2I, Group
from ...core.m3p2i.evaluate import LocalEvaluator
from ...core.m3p2i.rollout import RolloutBackend, get_state, state_from, state_slices
from ...core.types import Array, CostFn, EnvState, Trajectory
from .cases import Start
from .model import build_spec
from .scenario import PushPullScenario
from .world import PushPullWorld, world_to_rollout

STATES: dict[str, Start] = {
    "free": Start(robot=(-1.5, -1.0), box=(1.0, 1.0), dyn_pos=(2.5, -2.5), dyn_speed=0.0),
    "contact": Start(
        robot=(3.35, 0.0), box=(3.75, 0.0), goal=(3.75, 3.75), dyn_pos=(-2.5, -2.5), dyn_speed=0.0
    ),
    "push": Start(robot=(0.0, 2.4), box=(0.0, 2.0), dyn_pos=(2.5, -2.5), dyn_speed=0.0),
    "pull": Start(robot=(-0.4, 1.6), box=(0.0, 2.0), dyn_pos=(2.5, -2.5), dyn_speed=0.0),
    "corner": Start(
        robot=(3.2, 3.2), box=(3.75, 3.75), goal=(-3.75, 3.75), dyn_pos=(-2.5, -2.5), dyn_speed=0.0
    ),
    "wedged": Start(robot=(3.35, 3.75), box=(3.75, 3.75), dyn_pos=(-2.5, -2.5), dyn_speed=0.0),
    "obstacle": Start(robot=(2.0, 2.8), box=(2.0, 2.45), dyn_pos=(-2.5, -2.5), dyn_speed=0.0),
    "wall": Start(robot=(-3.0, 3.75), box=(-3.4, 3.75), dyn_pos=(2.5, -2.5), dyn_speed=0.0),
}


@dataclass(frozen=True)
class FidelityRow:
    """One state and candidate: errors in m against the world, cost rank correlation."""

    state: str
    model: str
    box_error_mean: float
    box_error_p90: float
    robot_error_mean: float
    cost_rank_corr: float


def _world_qpos(world: PushPullWorld, controls: Array) -> Array:
    """World rollouts of controls (M, T, nu) as rollout-model qpos (M, T, 5)."""
    m = world.model
    s0 = get_state(m, world.data)
    M, T, _ = controls.shape
    sub = int(round(0.05 / m.opt.timestep))
    with mj_rollout.Rollout(nthread=2) as r:
        state, _ = r.rollout(
            [m] * M,
            [mujoco.MjData(m) for _ in range(2)],
            np.tile(s0, (M, 1)),
            np.repeat(controls, sub, axis=1),
            nstep=T * sub,
        )
    sl = state_slices(m)
    st = state[:, sub - 1 :: sub]
    qpos, qvel = st[..., sl["qpos"]], st[..., sl["qvel"]]
    out = np.empty((M, T, 5))
    for i in range(M):
        for t in range(T):
            out[i, t] = world_to_rollout(qpos[i, t], qvel[i, t])[0]
    return out


def _model_qpos(model: mujoco.MjSpec | str, world: PushPullWorld, controls: Array) -> Array:
    """Rollouts of controls (M, T, nu) in ``model`` (a spec or MJCF text): qpos (M, T, nq)."""
    m = (
        model.compile()
        if isinstance(model, mujoco.MjSpec)
        else mujoco.MjModel.from_xml_string(model)
    )
    q, v = world.rollout_qpos_qvel()
    s0 = state_from(m, mujoco.MjData(m), q, v, world.time)
    with RolloutBackend(m, controls.shape[1], 0.05, controls.shape[0], 2) as b:
        return b.run(s0, controls).qpos.copy()


def _discounted_costs(
    qpos: Array,
    controls: Array,
    groups: list[Group],
    costs: Mapping[str, CostFn],
    env: EnvState,
    scenario: PushPullScenario,
    discount: Array,
) -> Array:
    """sum_t gamma^t C(x_t, v_t) per sample: qpos (M, T, 5), controls (M, T, nu) -> (M,)."""
    out = np.empty(qpos.shape[0])
    for g in groups:
        sl = slice(g.start, g.stop)
        traj = Trajectory(
            qpos=qpos[sl],
            qvel=np.zeros_like(qpos[sl]),
            ctrl=controls[sl],
            sensor=np.zeros((*qpos[sl].shape[:2], 0)),
            layout=scenario.layout,
            dt=scenario.cfg.controller.dt,
        )
        out[sl] = costs[g.key](traj, env) @ discount
    return out


def compare(
    candidates: Mapping[str, mujoco.MjSpec | str],
    states: Mapping[str, Start] = STATES,
    scenario: PushPullScenario | None = None,
    warmup: int = 6,
    stride: int = 2,
    seed: int = 1,
) -> list[FidelityRow]:
    """One row per state and candidate (name -> rollout-model spec or MJCF text)."""
    sc = scenario or PushPullScenario()
    cc = sc.cfg.controller
    disc: Array = cc.gamma ** np.arange(cc.horizon, dtype=np.float64)
    rows: list[FidelityRow] = []
    for sname, start in states.items():
        world = sc.world_of(start)
        bound = sc.skills(sc.fixed_specs("multi", world.goal))
        ctrl = M3P2I(cc, seed=seed)
        with RolloutBackend(
            sc.rollout_model,
            cc.horizon,
            cc.dt,
            len(bound.alternatives) * cc.samples_per_alternative,
            2,
        ) as backend:
            ev = LocalEvaluator(
                backend,
                sc.layout,
                sc.rollout_state(world.data.qpos, world.data.qvel, world.time),
                world.env(),
                bound.costs,
            )
            for _ in range(warmup):
                ctrl.step(bound.alternatives, ev)
            controls, groups = ctrl.sample(bound.alternatives)
        keep = np.arange(0, controls.shape[0], stride)
        controls = controls[keep]
        sub_groups = [
            Group(g.key, int(np.searchsorted(keep, g.start)), int(np.searchsorted(keep, g.stop)))
            for g in groups
        ]
        env = world.env()

        ref = _world_qpos(world, controls)
        ref_cost = _discounted_costs(ref, controls, sub_groups, bound.costs, env, sc, disc)
        for name, xml in candidates.items():
            q = _model_qpos(xml, world, controls)
            box = np.linalg.norm(q[:, -1, 2:4] - ref[:, -1, 2:4], axis=1)
            robot = np.linalg.norm(q[:, -1, 0:2] - ref[:, -1, 0:2], axis=1)
            cost = _discounted_costs(q, controls, sub_groups, bound.costs, env, sc, disc)
            ok = np.isfinite(cost)
            rho = float(spearmanr(ref_cost[ok], cost[ok]).statistic)
            rows.append(
                FidelityRow(
                    sname,
                    name,
                    float(box.mean()),
                    float(np.percentile(box, 90)),
                    float(robot.mean()),
                    rho,
                )
            )
    return rows


def main() -> None:
    """Print the table for the current rollout model."""
    sc = PushPullScenario()
    for r in compare({"rollout": build_spec(sc.cfg.arena, "rollout")}, scenario=sc):
        print(
            f"{r.state:9s} {r.model}: box {r.box_error_mean:.3f} (p90 {r.box_error_p90:.3f}) m, "
            f"robot {r.robot_error_mean:.3f} m, cost rank corr {r.cost_rank_corr:.3f}"
        )


if __name__ == "__main__":
    main()
