"""Round trips of every message through the codec, and rejection of bad payloads."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from m3p2i_aip.schemas import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Ack,
    BestTrajectory,
    Command,
    ConfigReply,
    ConfigRequest,
    ControllerState,
    DecodeError,
    Disturbance,
    Estop,
    Health,
    InfoRequest,
    Message,
    Observation,
    Plan,
    PlanAlternative,
    PlannerState,
    ResetReply,
    ResetRequest,
    RolloutGroup,
    RolloutRequest,
    RolloutResult,
    State,
    decode,
    encode,
)
from m3p2i_aip.schemas.messages import BridgeStatus
from pydantic import ValidationError

RNG = np.random.default_rng(0)
ALT_PUSH = PlanAlternative(action="push", params={"target": "box", "w": 1.5}, cost="push")
ALT_PULL = PlanAlternative(action="pull", params={"target": "box", "v": [0.1, 0.2]}, cost="pull")


def sample_messages() -> list[Message]:
    """One populated instance of every message type."""
    header = {"seq": 7, "sim_time": 1.25, "wall_time": 1.7e9}
    return [
        State(
            **header,
            robot="r1",
            scenario="push_pull",
            episode=3,
            qpos=RNG.normal(size=9),
            qvel=RNG.normal(size=8),
            extras={"dyn_obstacle_pos": np.array([1.0, 2.0, 0.05]), "m": np.eye(3)},
        ),
        Command(**header, robot="r1", episode=3, ctrl=np.array([0.5, -3.0]), for_sim_time=1.2),
        Command(
            **header,
            robot="r1",
            episode=3,
            ctrl=np.array([0.5, -3.0]),
            for_sim_time=1.2,
            plan=np.array([[0.5, -3.0], [0.4, -2.0]]),
            plan_start=1.25,
            plan_step=0.04,
        ),
        Observation(**header, robot="r1", episode=3, values={"goal": 0, "reach": 1}),
        Observation(
            **header, robot="r1", episode=3, values={"goal": 1}, extras={"goal": [-3.75, 3.75]}
        ),
        Plan(**header, robot="r1", episode=3, status="action", alternatives=[ALT_PUSH, ALT_PULL]),
        Disturbance(**header, robot="r1", kind="move_object", target="box", pose=np.ones(7)),
        ResetRequest(
            **header,
            scenario="push_pull",
            case="middle-corner",
            seed=4,
            goal_pose=np.array([-3.75, -3.75, 0.05]),
        ),
        ResetReply(**header, ok=True, episode=4),
        Estop(**header, robot="r1", engage=True, reason="a hand in the workspace"),
        BridgeStatus(**header, robot="r1", episode=3, held_by="guard", guard="qpos[0] = 3.6"),
        InfoRequest(**header),
        Ack(**header, ok=False, error="unknown target"),
        PlannerState(
            **header,
            robot="r1",
            episode=3,
            beliefs={"goal": np.array([0.2, 0.8])},
            free_energies={"push": 1.5, "pull": 2.5},
            status="action",
            alternatives=[ALT_PUSH],
            step_ms=0.4,
        ),
        ControllerState(
            **header,
            robot="r1",
            episode=3,
            alternatives=[ALT_PUSH, ALT_PULL],
            weight_shares=np.array([0.9, 0.1]),
            best_costs=np.array([10.0, 12.0]),
            eta=np.array([5.0, 4.0]),
            beta=np.array([0.1, 0.2]),
            timings_ms={"rollout": 20.0, "total": 25.0},
            rate_hz=25.0,
        ),
        ControllerState(
            **header,
            robot="r1",
            episode=3,
            alternatives=[ALT_PUSH],
            weight_shares=np.array([1.0]),
            best_costs=np.array([10.0]),
            eta=np.array([5.0]),
            beta=np.array([0.1]),
            config_version=2,
            config_changes={"weights.box_goal": 20.0, "controller.sampler.sigma": [2.0, 2.0]},
            best=[
                BestTrajectory(
                    key="push",
                    cost=10.0,
                    controls=RNG.normal(size=(15, 3)),
                    qpos=RNG.normal(size=(15, 5)),
                    cost_terms={"robot_box": 4.0, "box_goal": 6.0},
                )
            ],
        ),
        ConfigRequest(**header, values={"weights.box_goal": 20.0, "controller.horizon": 12}),
        ConfigReply(
            **header,
            robot="r1",
            ok=False,
            error="weights.box_gol: Extra inputs are not permitted",
            field="weights.box_gol",
            config={"weights": {"box_goal": 30.0}},
            version=1,
            changes={"weights.box_goal": 20.0},
        ),
        RolloutRequest(
            **header,
            request_id="req-1",
            scenario={"name": "push_pull", "dt": 0.05, "nested": {"a": [1, 2]}},
            initial_state=RNG.normal(size=20),
            controls=RNG.normal(size=(40, 15, 2)).astype(np.float32),
            groups=[
                RolloutGroup(key="push", cost="push", start=0, stop=20),
                RolloutGroup(key="pull", cost="pull", start=20, stop=40, cost_params={"w": 7.0}),
            ],
            env={"goal": np.array([-3.75, -3.75, 0.0])},
            env_time=1.2,
            deadline=1.7e9,
        ),
        RolloutResult(
            **header,
            request_id="req-1",
            worker_id="w0",
            costs=RNG.uniform(size=(40, 15)),
            compute_ms=12.5,
        ),
        Health(
            **header,
            service="bridge",
            id="0",
            status="ok",
            uptime_s=3.0,
            received={"m3p2i/r1/cmd": 10},
            rejected={"m3p2i/r1/cmd": 1},
        ),
    ]


SAMPLES = sample_messages()


def test_samples_cover_every_message_type() -> None:
    assert {type(m).__name__ for m in SAMPLES} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg: Message) -> None:
    back = decode(encode(msg), type(msg))
    assert back == msg
    assert back.schema_version == SCHEMA_VERSION
    # JSON form round-trips too (arrays as base64 maps)
    assert type(msg).model_validate_json(msg.model_dump_json()) == msg


def test_arrays_keep_dtype_and_shape() -> None:
    req = next(m for m in SAMPLES if isinstance(m, RolloutRequest))
    back = decode(encode(req), RolloutRequest)
    assert back.controls.dtype == np.float32
    assert back.controls.shape == (40, 15, 2)
    assert back.controls.flags.writeable
    state = next(m for m in SAMPLES if isinstance(m, State))
    assert decode(encode(state), State).extras["m"].shape == (3, 3)


def test_arrays_travel_as_binary() -> None:
    costs = RNG.uniform(size=(400, 15))
    msg = RolloutResult(request_id="x", worker_id="w", costs=costs, compute_ms=1.0)
    raw = encode(msg)
    as_lists = msgpack.packb(msg.model_dump(mode="python") | {"costs": costs.tolist()})
    assert costs.nbytes <= len(raw) < costs.nbytes + 300
    assert len(raw) < 0.95 * len(as_lists)
    wire = msgpack.unpackb(raw)
    assert wire["costs"]["dtype"] == "float64"
    assert isinstance(wire["costs"]["data"], bytes)


def test_python_construction_casts_safely() -> None:
    cmd = Command(robot="r", episode=0, ctrl=[1, 2], for_sim_time=0.0)
    assert cmd.ctrl.dtype == np.float64
    with pytest.raises(ValidationError, match="cast safely"):
        RolloutResult(
            request_id="x",
            worker_id="w",
            costs=np.ones((2, 2), dtype=np.complex128),
            compute_ms=0.0,
        )
    with pytest.raises(ValidationError, match="shape"):
        Command(robot="r", episode=0, ctrl=np.ones((2, 2)), for_sim_time=0.0)
    with pytest.raises(ValidationError, match="NaN"):
        Command(robot="r", episode=0, ctrl=[math.nan], for_sim_time=0.0)
    with pytest.raises(ValidationError, match="finite"):
        Command(robot="r", episode=0, ctrl=[0.0], for_sim_time=math.inf)


def test_model_rules() -> None:
    with pytest.raises(ValidationError, match="at least one alternative"):
        Plan(robot="r", episode=0, status="action")
    assert Plan(robot="r", episode=0, status="idle_success").alternatives == []
    idle = ControllerState(robot="r", episode=0)
    assert idle.weight_shares.shape == (0,)
    assert decode(encode(idle), ControllerState) == idle
    with pytest.raises(ValidationError, match="needs a pose"):
        Disturbance(robot="r", kind="move_object", target="box")
    with pytest.raises(ValidationError, match="needs a velocity"):
        Disturbance(robot="r", kind="start_obstacle", target="dyn")
    with pytest.raises(ValidationError, match="shape"):
        Disturbance(robot="r", kind="move_object", target="box", pose=np.ones(5))
    with pytest.raises(ValidationError, match="one entry per alternative"):
        ControllerState(
            robot="r",
            episode=0,
            alternatives=[ALT_PUSH],
            weight_shares=[1.0, 0.0],
            best_costs=[1.0],
            eta=[1.0],
            beta=[1.0],
        )
    groups = [
        RolloutGroup(key="a", cost="push", start=0, stop=3),
        RolloutGroup(key="b", cost="pull", start=2, stop=4),
    ]
    with pytest.raises(ValidationError, match="overlap"):
        RolloutRequest(
            request_id="x",
            scenario={},
            initial_state=[0.0],
            controls=np.zeros((4, 2, 1)),
            groups=groups,
            deadline=0.0,
        )
    with pytest.raises(ValidationError, match="stop <= M"):
        RolloutRequest(
            request_id="x",
            scenario={},
            initial_state=[0.0],
            controls=np.zeros((2, 2, 1)),
            groups=groups[:1],
            deadline=0.0,
        )
    with pytest.raises(ValidationError, match="Extra inputs"):
        Ack(ok=True, surprise=1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="pattern"):
        Command(robot="r/x", episode=0, ctrl=[0.0], for_sim_time=0.0)
    with pytest.raises(ValidationError, match="schema_version"):
        Ack(ok=True, schema_version=SCHEMA_VERSION + 1)


def _wire(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg))


STATE = SAMPLES[0]


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"", "not valid msgpack"),
        (bytes(RNG.integers(0, 256, size=64, dtype=np.uint8)), "msgpack|map"),
        (msgpack.packb([1, 2, 3]), "must be a msgpack map"),
        (msgpack.packb(_wire(STATE) | {"schema_version": SCHEMA_VERSION + 1}), "schema_version"),
        (
            msgpack.packb({k: v for k, v in _wire(STATE).items() if k != "schema_version"}),
            "schema_version None",
        ),
        (msgpack.packb(_wire(STATE) | {"seq": "7"}), "seq"),
        (msgpack.packb(_wire(STATE) | {"robot": b"r1"}), "robot"),
        (msgpack.packb(_wire(STATE) | {"episode": 1.0}), "episode"),
        (msgpack.packb(_wire(STATE) | {"sim_time": math.nan}), "finite"),
        (msgpack.packb(_wire(STATE) | {"extra": 1}), "Extra inputs"),
        (msgpack.packb(_wire(STATE) | {"qpos": [0.0, 1.0]}), "array map"),
        (
            msgpack.packb(
                _wire(STATE)
                | {
                    "qpos": {
                        "dtype": "float64",
                        "shape": [1],
                        "data": np.array([math.nan]).tobytes(),
                    }
                }
            ),
            "NaN",
        ),
        (
            msgpack.packb(_wire(STATE) | {"qpos": {"dtype": "object", "shape": [1], "data": b"x"}}),
            "dtype",
        ),
        (
            msgpack.packb(
                _wire(STATE) | {"qpos": {"dtype": "float64", "shape": [3], "data": b"\x00" * 8}}
            ),
            "needs 24",
        ),
        (
            msgpack.packb(
                _wire(STATE) | {"qpos": {"dtype": "float64", "shape": [1 << 30], "data": b""}}
            ),
            "exceeds the limit",
        ),
        (
            msgpack.packb(
                _wire(STATE) | {"qpos": {"dtype": "float64", "shape": [2, -1], "data": b""}}
            ),
            "shape",
        ),
        (
            msgpack.packb(
                _wire(STATE) | {"qvel": {"dtype": "float64", "shape": [2, 2], "data": b"\x00" * 32}}
            ),
            "shape",
        ),
    ],
)
def test_decode_rejects(payload: bytes, match: str) -> None:
    with pytest.raises(DecodeError, match=match):
        decode(payload, State)


def test_decode_rejects_oversize_payload_and_wrong_type() -> None:
    raw = encode(STATE)
    with pytest.raises(DecodeError, match="exceeds the limit"):
        decode(raw, State, max_payload=len(raw) - 1)
    with pytest.raises(DecodeError, match="must be bytes"):
        decode("text", State)  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match="Command"):
        decode(raw, Command)
    assert issubclass(DecodeError, ValueError)


def test_decode_rejects_random_bytes_always() -> None:
    rng = np.random.default_rng(1)
    for _ in range(300):
        blob = bytes(rng.integers(0, 256, size=int(rng.integers(1, 200)), dtype=np.uint8))
        with pytest.raises(DecodeError):
            decode(blob, State)


def test_arrays_of_any_layout_and_byte_order_travel() -> None:
    strided = np.arange(18.0)[::2]  # not C-contiguous
    big = np.arange(3.0).astype(">f8")  # big-endian input
    fortran = np.asfortranarray(np.arange(6.0).reshape(2, 3))
    msg = State(robot="r1", scenario="s", episode=0, qpos=strided, qvel=big, extras={"m": fortran})
    back = decode(encode(msg), State)
    assert np.array_equal(back.qpos, strided) and np.array_equal(back.qvel, [0.0, 1.0, 2.0])
    assert back.qvel.dtype == np.float64 and back.qvel.dtype.isnative
    assert np.array_equal(back.extras["m"], fortran) and back.extras["m"].flags.c_contiguous


def test_finite_check_is_exact() -> None:
    # finite elements whose sum overflows are finite; one inf or NaN among them is not
    # (guards a cheaper check by the sum, which would need this)
    huge = np.array([1e308, 1e308, -1e308])
    assert Command(robot="r", episode=0, ctrl=huge, for_sim_time=0.0).ctrl[0] == 1e308
    for bad in ([1e308, 1e308, math.inf], [math.inf, -math.inf], [0.0, math.nan]):
        with pytest.raises(ValidationError, match="NaN or inf"):
            Command(robot="r", episode=0, ctrl=bad, for_sim_time=0.0)
    wire = _wire(Command(robot="r", episode=0, ctrl=[0.0, 0.0], for_sim_time=0.0))
    inf32 = {"dtype": "float32", "shape": [2], "data": np.array([1, np.inf], "<f4").tobytes()}
    with pytest.raises(DecodeError, match="NaN or inf"):
        decode(msgpack.packb(wire | {"ctrl": inf32}), Command)


def _dump_encode(msg: Message) -> bytes:
    """The encoding by pydantic's serializer, which ``encode`` must reproduce byte for byte."""

    def default(obj: object) -> object:
        if isinstance(obj, np.ndarray):
            return {"dtype": obj.dtype.name, "shape": list(obj.shape), "data": obj.tobytes()}
        raise TypeError(type(obj).__name__)

    return msgpack.packb(msg.model_dump(mode="python"), default=default, use_bin_type=True)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_encode_matches_the_serializer(msg: Message) -> None:
    assert encode(msg) == _dump_encode(msg)
    copied = msg.model_copy(update={"seq": 99, "wall_time": 2.0e9})
    assert encode(copied) == _dump_encode(copied)
    assert decode(encode(copied), type(msg)).seq == 99


def test_a_commands_plan_comes_whole_with_its_times_and_gives_the_row_of_a_time() -> None:
    plan = np.array([[0.5, -3.0], [0.4, -2.0], [0.3, -1.0]])
    cmd = Command(robot="r", episode=1, ctrl=plan[0], for_sim_time=1.0, plan=plan,
                  plan_start=1.02, plan_step=0.04)  # fmt: skip
    rows = [cmd.plan_row(t) for t in (0.99, 1.0, 1.059, 1.06, 1.1, 1.139, 1.14)]
    assert rows == [0, 0, 0, 1, 2, 2, None]
    assert Command(robot="r", episode=1, ctrl=[0.0], for_sim_time=0.0).plan_row(0.0) is None
    for bad, match in [
        ({"plan_start": None}, "come together"),
        ({"plan": np.ones((3, 3))}, "nu = 2"),
        ({"plan": np.ones((0, 2))}, "1 <= H"),
        ({"plan_start": 0.5}, "before for_sim_time"),
        ({"plan_step": 0.0}, "greater than 0"),
        ({"plan": np.full((3, 2), np.nan)}, "NaN or inf"),
    ]:
        fields = dict(cmd) | bad
        with pytest.raises(ValidationError, match=match):
            Command(**fields)
