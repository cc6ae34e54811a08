"""Parameters of the push-pull arena (REFERENCE geometry), in metres, kg, seconds."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ArenaConfig(BaseModel):
    """The arena, the robot, the box and the obstacles.

    half_size: the arena's inner half width (walls' inner faces at
    +-(half_size - wall_thickness_ref / 2), 3.95 m for the reference);
    all positions are (x, y) in the world frame.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    half_size: float = Field(default=4.0, gt=1.0)
    wall_inner: float = Field(default=3.95, gt=1.0)
    wall_thickness: float = Field(default=1.0, gt=0.05)
    wall_height: float = Field(default=0.5, gt=0.05)
    robot_radius: float = Field(default=0.2, gt=0.01)
    robot_height: float = Field(default=0.1, gt=0.01)
    robot_mass: float = Field(default=10.0, gt=0)
    robot_kv: float = Field(default=400.0, gt=0, description="velocity actuator gain, N s/m")
    robot_force_limit: float = Field(default=200.0, gt=0, description="actuator force bound, N")
    speed_limit: float = Field(default=3.0, gt=0, description="command bound per axis, m/s")
    box_size: tuple[float, float, float] = (0.4, 0.4, 0.1)
    box_mass: float = Field(default=1.0, gt=0)
    box_friction: float = Field(default=0.5, ge=0, description="box-floor friction")
    wall_friction: float = Field(
        default=0.05, ge=0, description="walls and box-robot contact; the rollout model has none"
    )
    suction_gain: float = Field(default=60.0, ge=0, description="suction force at contact, N")
    suction_reach: float = Field(
        default=0.56, gt=0.45, description="centre distance where suction ends, m"
    )
    fixed_obstacle_pos: tuple[float, float] = (2.0, 2.0)
    fixed_obstacle_size: tuple[float, float, float] = (0.3, 0.4, 0.5)
    dyn_obstacle_size: tuple[float, float, float] = (0.4, 0.4, 0.1)
    dyn_obstacle_speed: float = Field(default=0.2, ge=0)
    dyn_obstacle_max_force: float = Field(
        default=200.0, gt=0, description="contact normal force (N) at which the obstacle turns back"
    )
    goal_size: float = Field(default=0.45, gt=0)
    world_timestep: float = Field(default=0.005, gt=0)
    rollout_timestep: float = Field(default=0.05, gt=0)

    @property
    def box_half(self) -> float:
        """Half the box's footprint edge (m)."""
        return self.box_size[0] / 2
