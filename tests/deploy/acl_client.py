"""A client of the ACL tests, run in a network namespace (the robot's or an intruder's
host): opens one Zenoh session per identity to the router, then, all identities at
once, puts Commands on ``m3p2i/<robot>/cmd`` (through a declared publisher, as the
controller does, and with plain session puts) and sends the queries it is asked to
(``disturb``: a Disturbance to ``bridge/disturbance``; ``reset``; ``estop``).

    python tests/deploy/acl_client.py '<json spec>'

spec: ``{"endpoint", "ca", "robot", "ctrl": [...], "seconds", "identities": [{"name",
"config"?, "user"?, "password"?, "cert"?, "key"?, "actions": [...]}]}`` (actions:
``command``, ``disturb``, ``reset``, ``estop``; ``listen``: count the paced States heard
meanwhile).
Prints one JSON line: ``{name: {"opened", "error", "sent", "heard", "<action>": [replies]}}``,
a reply being ``ack:<ok>``, ``reset:<ok>`` or ``err:<text>``.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import zenoh
from m3p2i_aip.schemas.codec import decode, encode
from m3p2i_aip.schemas.keys import RobotKeys
from m3p2i_aip.schemas.messages import Ack, Command, Disturbance, Estop, ResetReply, ResetRequest

OPEN_TIMEOUT_MS = 1500
QUERY_TIMEOUT_S = 1.0


def _config(spec: dict[str, Any], ident: dict[str, Any]) -> zenoh.Config:
    conf = zenoh.Config.from_file(ident["config"]) if ident.get("config") else zenoh.Config()

    def put(path: str, value: object) -> None:
        conf.insert_json5(path, json.dumps(value))

    put("mode", "client")
    put("connect/endpoints", [spec["endpoint"]])
    put("connect/timeout_ms", OPEN_TIMEOUT_MS)
    put("connect/exit_on_failure", True)
    put("scouting/multicast/enabled", False)
    put("transport/link/tls/root_ca_certificate", spec["ca"])
    if ident.get("user") is not None:
        put("transport/auth/usrpwd/user", ident["user"])
        put("transport/auth/usrpwd/password", ident["password"])
    if ident.get("cert"):
        put("transport/link/tls/enable_mtls", True)
        put("transport/link/tls/connect_certificate", ident["cert"])
        put("transport/link/tls/connect_private_key", ident["key"])
    return conf


def _reply(action: str, reply: zenoh.Reply) -> str:
    if reply.ok is None:
        return "err:" + reply.err.payload.to_bytes().decode("utf-8", "replace")
    data = reply.ok.payload.to_bytes()
    if action == "reset":
        return f"reset:{decode(data, ResetReply).ok}"
    return f"ack:{decode(data, Ack).ok}"


def main() -> int:
    spec = json.loads(sys.argv[1])
    rk = RobotKeys(spec["robot"])
    robot = spec["robot"]
    requests = {
        "disturb": (
            rk.bridge_disturbance,
            Disturbance(robot=robot, kind="stop_obstacle", target="dyn_obstacle"),
        ),
        "reset": (rk.bridge_reset, ResetRequest(scenario="push-pull", case="middle-corner")),
        "estop": (rk.bridge_estop, Estop(robot=robot, engage=True, reason="acl test")),
    }
    out: dict[str, dict[str, Any]] = {}
    sessions: dict[str, zenoh.Session] = {}
    for ident in spec["identities"]:
        name = ident["name"]
        try:
            sessions[name] = zenoh.open(_config(spec, ident))
            out[name] = {"opened": True}
        except zenoh.ZError as exc:
            out[name] = {"opened": False, "error": str(exc)[:200]}
    try:
        actions = {
            i["name"]: list(i.get("actions", ()))
            for i in spec["identities"]
            if i["name"] in sessions
        }
        heard: dict[str, list[int]] = {}
        listeners = []
        for name, acts in actions.items():
            if "listen" in acts:
                heard[name] = []
                listeners.append(
                    sessions[name].declare_subscriber(
                        rk.state_paced, lambda sample, box=heard[name]: box.append(1)
                    )
                )
        publishers = {
            name: sessions[name].declare_publisher(rk.cmd)
            for name, acts in actions.items()
            if "command" in acts
        }
        pending = {
            (name, action): sessions[name].get(
                requests[action][0], payload=encode(requests[action][1]), timeout=QUERY_TIMEOUT_S
            )
            for name, acts in actions.items()
            for action in acts
            if action in requests
        }
        if publishers:
            deadline = time.monotonic() + float(spec.get("seconds", 1.0))
            sent = 0
            while time.monotonic() < deadline:
                payload = encode(
                    Command(robot=robot, episode=1, ctrl=spec["ctrl"], for_sim_time=0.0)
                )
                for name, pub in publishers.items():
                    pub.put(payload)
                    sessions[name].put(rk.cmd, payload)
                sent += 2
                time.sleep(0.05)
            for name in publishers:
                out[name]["sent"] = sent
        for name, box in heard.items():
            out[name]["heard"] = len(box)
        for (name, action), replies in pending.items():
            out[name][action] = [_reply(action, r) for r in replies]
    finally:
        for session in sessions.values():
            session.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
