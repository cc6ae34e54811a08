#!/usr/bin/env python3
"""A robot bridge written without m3p2i_aip: the template for one in another language.

It uses only ``eclipse-zenoh``, ``msgpack``, ``mujoco`` and the standard
library, and speaks the wire contract as the committed JSON Schemas describe it
(``schemas/json/*.schema.json``): every message is a msgpack map of the model's
fields; a numpy array is the map ``{"dtype": "float64", "shape": [n], "data":
<bin: n little-endian doubles>}``. It

- steps the world model that ``m3p2i export world`` writes (MJCF with the start
  as keyframe ``m3p2i.start`` and, in ``<custom>``, the scenario, case, seed,
  the holding command and how to make each State extra) in real time;
- publishes a ``State`` on ``m3p2i/<robot>/state`` at ``--rate`` Hz, and the first
  State of each control period of sim time (``m3p2i.control_period``) on
  ``m3p2i/<robot>/state/paced`` too: the stream the observer and the other services
  at the control rate take;
- applies the newest ``Command`` from ``m3p2i/<robot>/cmd`` (episode and robot
  checked; held when the newest is older than ``--command-timeout`` s), playing its
  ``plan`` when it has one: at each tick the row for the sim time (row k from
  ``k * plan_step`` after the plan's start: ``plan_start``, or the tick that first
  applied the command when that was later), held past the last row;
- answers ``m3p2i/<robot>/bridge/reset`` (``ResetRequest -> ResetReply``: the
  file's own case and seed only) and ``m3p2i/<robot>/bridge/estop``
  (``Estop -> Ack``);
- declares the liveliness token ``@m3p2i/<robot>/bridge/<id>``.

Run it against a stack started without its simulated bridge::

    m3p2i export world push-pull --case middle-corner --seed 0 -o world.xml
    m3p2i up push-pull --case middle-corner --seed 0 --skip bridge --clock realtime &
    python examples/minimal_bridge.py --connect tcp/127.0.0.1:7447 --world world.xml

In another language: the same three pieces (a Zenoh session, msgpack maps, a
MuJoCo model or your robot's driver) and the field lists below.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import struct
import sys
import threading
import time
from typing import Any

import msgpack
import mujoco
import zenoh

log = logging.getLogger("minimal_bridge")

START_KEY = "m3p2i.start"


# -- the wire: msgpack maps, arrays as typed binary ---------------------------------------
def array(values: Any) -> dict[str, Any]:
    """A float64 vector as the wire's array map."""
    flat = [float(v) for v in values]
    return {"dtype": "float64", "shape": [len(flat)], "data": struct.pack(f"<{len(flat)}d", *flat)}


def matrix(value: Any) -> list[list[float]] | None:
    """The rows of a wire array map of two dimensions (None if it is not one)."""
    if not isinstance(value, dict) or value.get("dtype") != "float64":
        return None
    shape, data = value.get("shape"), value.get("data")
    if not (isinstance(shape, list) and len(shape) == 2 and isinstance(data, bytes)):
        return None
    rows, cols = shape
    if len(data) != 8 * rows * cols:
        return None
    flat = struct.unpack(f"<{rows * cols}d", data)
    return [list(flat[r * cols : (r + 1) * cols]) for r in range(rows)]


def vector(value: Any) -> list[float] | None:
    """The floats of a wire array map of one dimension (None if it is not one)."""
    if not isinstance(value, dict) or value.get("dtype") != "float64":
        return None
    shape, data = value.get("shape"), value.get("data")
    if not (isinstance(shape, list) and len(shape) == 1 and isinstance(data, bytes)):
        return None
    if len(data) != 8 * shape[0]:
        return None
    return list(struct.unpack(f"<{shape[0]}d", data))


def play(cmd: dict[str, Any], sim_time: float, hold: list[float]) -> list[float]:
    """What a fresh command applies at ``sim_time``: its plan's row of that time (row 0
    before the plan's start), ``hold`` past its last row; ``ctrl`` without a plan."""
    plan = cmd["plan"]
    if plan is None:
        return cmd["ctrl"]
    k = max(math.floor((sim_time - cmd["anchor"]) / cmd["step"] + 1e-9), 0)
    return plan[k] if k < len(plan) else hold


class World:
    """The exported world model, its start and how its States are made."""

    def __init__(self, path: str) -> None:
        self.model = mujoco.MjModel.from_xml_path(path)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.scenario = self.text("m3p2i.scenario")
        self.case = self.text("m3p2i.case")
        self.seed = int(self.numeric("m3p2i.seed")[0])
        self.schema_version = int(self.numeric("m3p2i.schema_version")[0])
        self.hold = self.numeric("m3p2i.ctrl_hold")
        self.control_period = self.numeric("m3p2i.control_period")[0]
        self.constants: dict[str, list[float]] = {}
        self.qpos_slices: dict[str, tuple[int, int]] = {}
        for i in range(m.nnumeric):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_NUMERIC, i)
            if name.startswith("m3p2i.extra."):
                self.constants[name.removeprefix("m3p2i.extra.")] = self.numeric(name)
            elif name.startswith("m3p2i.qpos_extra."):
                start, stop = (int(v) for v in self.numeric(name))
                self.qpos_slices[name.removeprefix("m3p2i.qpos_extra.")] = (start, stop)
        self.key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, START_KEY)
        if self.key < 0:
            raise ValueError(f"{path}: no keyframe {START_KEY!r} (m3p2i export world writes it)")
        self.reset()

    def text(self, name: str) -> str:
        m = self.model
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, name)
        if i < 0:
            raise ValueError(f"the world file has no custom text {name!r}")
        adr, size = int(m.text_adr[i]), int(m.text_size[i])
        return bytes(m.text_data[adr : adr + size - 1]).decode("utf-8")

    def numeric(self, name: str) -> list[float]:
        m = self.model
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
        if i < 0:
            raise ValueError(f"the world file has no custom numeric {name!r}")
        adr, size = int(m.numeric_adr[i]), int(m.numeric_size[i])
        return [float(v) for v in m.numeric_data[adr : adr + size]]

    def reset(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.key)
        self.data.ctrl[:] = self.hold

    def step(self, ctrl: list[float], duration: float) -> None:
        self.data.ctrl[:] = ctrl
        for _ in range(max(1, round(duration / self.model.opt.timestep))):
            mujoco.mj_step(self.model, self.data)

    def extras(self) -> dict[str, Any]:
        qpos = self.data.qpos
        out = {name: array(values) for name, values in self.constants.items()}
        for name, (start, stop) in self.qpos_slices.items():
            out[name] = array(qpos[start:stop])
        return out


class Bridge:
    """The bridge: one lock around the world, the newest command and the episode."""

    def __init__(self, world: World, args: argparse.Namespace) -> None:
        self.world = world
        self.robot = args.robot
        self.rate = args.rate
        self.timeout = args.command_timeout
        self.lock = threading.Lock()
        self.episode = 0
        self.seq = 0
        # {"ctrl", "for_sim_time", "received", "plan" (rows or None), "start", "step"}
        self.cmd: dict[str, Any] | None = None
        self.applied: dict[str, Any] | None = None
        self.latency: float | None = None
        self.paced_at = (0, -1)  # (episode, control period) of the last paced State
        self.estopped = False
        self.stop = threading.Event()
        self.counts = {"states": 0, "commands": 0, "refused": 0}

    def header(self, sim_time: float) -> dict[str, Any]:
        return {
            "schema_version": self.world.schema_version,
            "seq": 0,
            "sim_time": float(sim_time),
            "wall_time": time.time(),
        }

    # -- handlers (on Zenoh's threads: short, under the lock) -----------------------------
    def on_command(self, sample: zenoh.Sample) -> None:
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            ctrl = vector(msg["ctrl"])
            ok = (
                msg.get("schema_version") == self.world.schema_version
                and msg.get("robot") == self.robot
                and ctrl is not None
                and len(ctrl) == self.world.model.nu
                and all(abs(v) < float("inf") for v in ctrl)
            )
            for_time = float(msg["for_sim_time"])
            episode = msg["episode"]
            plan = None
            if msg.get("plan") is not None:
                plan = matrix(msg["plan"])
                start, step = float(msg["plan_start"]), float(msg["plan_step"])
                ok = ok and plan is not None and step > 0 and len(plan) > 0
                ok = ok and all(len(r) == len(ctrl or ()) for r in plan or ())
                ok = ok and all(abs(v) < float("inf") for r in plan or () for v in r)
        except Exception:
            ok = False
        if not ok:
            self.counts["refused"] += 1
            return
        with self.lock:
            held = self.cmd
            if self.estopped or episode != self.episode or self.episode == 0:
                return
            if for_time > self.world.data.time + 1e-6:  # ahead of the robot's clock
                self.counts["refused"] += 1
                return
            if held is not None and for_time <= held["for_sim_time"] + 1e-6:
                return  # not newer than the one held
            self.cmd = {"ctrl": ctrl, "for_sim_time": for_time, "received": time.monotonic(),
                        "plan": plan}  # fmt: skip
            if plan is not None:
                self.cmd.update(start=start, step=step)
            self.counts["commands"] += 1

    def on_reset(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            req = msgpack.unpackb(payload, raw=False) if payload else {}
            error = self.refusal(req)
        except Exception as exc:
            error = f"payload: not a ResetRequest ({type(exc).__name__})"
        with self.lock:
            if not error:
                self.world.reset()
                self.episode += 1
                self.cmd = self.applied = None
                self.latency = None
                log.info("reset: episode %d (%s, seed %d)", self.episode, self.world.case,
                         self.world.seed)  # fmt: skip
            reply = {**self.header(self.world.data.time), "ok": not error, "error": error,
                     "episode": self.episode}  # fmt: skip
        query.reply(query.key_expr, msgpack.packb(reply, use_bin_type=True))

    def refusal(self, req: dict[str, Any]) -> str:
        """Why this bridge cannot start the episode ``req`` asks for ("" if it can)."""
        w = self.world
        if req.get("schema_version") != w.schema_version:
            return f"schema_version: expected {w.schema_version}"
        if req.get("scenario") != w.scenario:
            return f"scenario: this bridge runs {w.scenario!r}, not {req.get('scenario')!r}"
        if req.get("case") != w.case or req.get("seed", 0) != w.seed:
            return (f"case: this bridge's world file is {w.case} seed {w.seed}; export the one "
                    f"you want with m3p2i export world")  # fmt: skip
        for name in ("robot_pose", "box_pose", "goal_pose"):
            if req.get(name) is not None:
                return f"{name}: this bridge starts only at its world file's start"
        if req.get("options"):
            return "options: this bridge takes no episode options"
        return ""

    def on_estop(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            req = msgpack.unpackb(payload, raw=False)
            ok = req.get("robot") == self.robot
            error = "" if ok else f"robot: this bridge is {self.robot!r}'s"
        except Exception as exc:
            ok, error = False, f"payload: not an Estop ({type(exc).__name__})"
        if ok:
            with self.lock:
                self.estopped = bool(req.get("engage", True))
                self.cmd = None
                if self.estopped:
                    self.world.data.ctrl[:] = self.world.hold
            log.warning("emergency stop %s", "engaged" if self.estopped else "cleared")
        with self.lock:
            reply = {**self.header(self.world.data.time), "ok": ok, "error": error}
        query.reply(query.key_expr, msgpack.packb(reply, use_bin_type=True))

    # -- the clock: step, publish, at the rate --------------------------------------------
    def tick(self) -> tuple[bytes, bool] | None:
        """One period: apply the newest fresh command (or hold), step, make the State;
        whether it is the first of its control period (for ``state/paced``)."""
        period = 1.0 / self.rate
        w = self.world
        with self.lock:
            if self.episode == 0:
                return None
            cmd = self.cmd
            fresh = cmd is not None and time.monotonic() - cmd["received"] <= self.timeout
            if fresh and cmd is not None and not self.estopped:
                if cmd is not self.applied:
                    self.applied = cmd
                    self.latency = max(w.data.time - cmd["for_sim_time"], 0.0)
                    cmd["anchor"] = max(cmd.get("start", 0.0), w.data.time)
                ctrl = play(cmd, w.data.time, list(w.hold))
            else:
                ctrl = w.hold
            w.step(ctrl, period)
            state = {
                **self.header(w.data.time),
                "seq": self.seq,
                "robot": self.robot,
                "scenario": w.scenario,
                "episode": self.episode,
                "qpos": array(w.data.qpos),
                "qvel": array(w.data.qvel),
                "extras": w.extras(),
                "command_latency": self.latency,
            }
            self.seq += 1
            self.counts["states"] += 1
            period = (self.episode, int(w.data.time / w.control_period + 1e-6))
            paced, self.paced_at = period != self.paced_at, period
        return msgpack.packb(state, use_bin_type=True), paced

    def run(self, session: zenoh.Session, service_id: str) -> None:
        prefix = f"m3p2i/{self.robot}"
        publisher = session.declare_publisher(f"{prefix}/state")
        paced = session.declare_publisher(f"{prefix}/state/paced")
        subs: list[Any] = [
            session.declare_subscriber(f"{prefix}/cmd", self.on_command),
            session.declare_queryable(f"{prefix}/bridge/reset", self.on_reset),
            session.declare_queryable(f"{prefix}/bridge/estop", self.on_estop),
        ]
        token = session.liveliness().declare_token(f"@m3p2i/{self.robot}/bridge/{service_id}")
        log.info("%s bridge for robot %s up (%s %s seed %d)", self.world.scenario, self.robot,
                 self.world.scenario, self.world.case, self.world.seed)  # fmt: skip
        period = 1.0 / self.rate
        next_tick = time.monotonic()
        try:
            while not self.stop.is_set():
                tick = self.tick()
                if tick is not None:
                    publisher.put(tick[0])
                    if tick[1]:
                        paced.put(tick[0])
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay < -period:  # fell behind: do not try to catch up
                    next_tick = time.monotonic()
                elif delay > 0:
                    self.stop.wait(delay)
        finally:
            token.undeclare()
            for entity in subs:
                entity.undeclare()
            publisher.undeclare()
            paced.undeclare()
            log.info("stopped: %s", self.counts)


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """A Zenoh client (or peer) of ``--connect``, multicast scouting off; retried."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + args.connect_timeout
    while True:
        try:
            return zenoh.open(conf)
        except Exception as exc:  # the router may not be up yet
            if time.monotonic() > deadline:
                raise SystemExit(f"minimal_bridge: cannot reach {args.connect}: {exc}") from None
            time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--connect", required=True, help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--world", required=True, help="MJCF written by m3p2i export world")
    p.add_argument("--robot", default="robot0", help="robot namespace")
    p.add_argument("--id", default="0", help="this bridge's id (liveliness token)")
    p.add_argument("--mode", default="client", choices=["client", "peer"])
    p.add_argument("--rate", type=float, default=100.0, help="State rate, Hz")
    p.add_argument("--command-timeout", type=float, default=0.2, help="hold after this, s")
    p.add_argument("--connect-timeout", type=float, default=30.0, help="s to reach the router")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(message)s")
    try:
        world = World(args.world)
    except ValueError as exc:
        print(f"minimal_bridge: error: --world: {exc}", file=sys.stderr)
        return 2
    bridge = Bridge(world, args)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: bridge.stop.set())
    session = open_session(args)
    try:
        bridge.run(session, args.id)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
