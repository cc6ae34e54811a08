"""Access control on the router, across network namespaces, with TLS and user/password.

The router runs in the root namespace with deploy/zenoh/router-tls-auth-acl.json5 (the
checked-in output of `m3p2i acl`), certificates and passwords from deploy/make-tls.sh
(one user per role, and a `guest` who holds none), listening on the host end of a veth
pair. A real bridge node (BridgeNode + SimBridge, push-pull, lock-step) is a client of
it with the bridge's identity; tests/deploy/acl_client.py, run inside the namespace,
plays every other identity:

- without credentials, or with a wrong password, the session is refused at open;
- every authenticated identity but the controller's putting Commands on
  `m3p2i/robot0/cmd` (through a declared publisher and with plain puts): the bridge
  receives none (its `cmd` count stays 0) and does not step; every identity but the
  injector's asking `bridge/disturbance`: no reply, nothing applied; nor may the
  controller or a guest reset or stop the robot, nor a guest read its State;
- the controller's Commands are received and step the robot, the injector's
  disturbance is applied (its Ack says so);
- with mutual TLS the same holds for identities given by certificate common names.

A slow test runs the whole stack under the ACL (`m3p2i serve` per service, each with
its role's credentials; the bridge in the namespace) and follows a lock-step episode
with the operator's identity.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.schemas import keys
from m3p2i_aip.schemas.messages import (
    Ack,
    BridgeStatus,
    Disturbance,
    InfoRequest,
    ResetReply,
    ResetRequest,
)
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.runtime import Bus, BusSettings, NoReplyError, Router, open_bus
from m3p2i_aip.services.runtime.acl import ROLES, Identity, access_control, render_json5

from tests.netns import (
    DEPLOY_ZENOH,
    NetnsLink,
    free_tcp_port,
    netns_unavailable,
    veth_namespace,
    wait_tcp_listening,
)
from tests.support import scenario_bundle, wait_for

_REASON = netns_unavailable() or (
    "openssl is not installed (apt-get install openssl)"
    if shutil.which("openssl") is None
    else None
)
pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(_REASON is not None, reason=_REASON or ""),
]

REPO = Path(__file__).resolve().parents[2]
MAKE_TLS = REPO / "deploy" / "make-tls.sh"
ACL_CLIENT = Path(__file__).with_name("acl_client.py")
ACL_FILE = DEPLOY_ZENOH / "router-tls-auth-acl.json5"
ROBOT = "robot0"
RK = keys.RobotKeys(ROBOT)
USERS = (*ROLES, "guest")
CHILD_TIMEOUT_S = 30.0
#: A push-pull command (x and y velocity, m/s; suction off): it would move the robot.
CTRL = [0.5, 0.0, 0.0]


@dataclass(frozen=True)
class Pki:
    """What deploy/make-tls.sh made: the directory and the user -> password table."""

    dir: Path
    passwords: dict[str, str]

    @property
    def ca(self) -> Path:
        return self.dir / "ca.pem"

    def client(self, user: str) -> Path:
        return self.dir / f"client-{user}.json5"


@pytest.fixture(scope="module")
def link() -> Iterator[NetnsLink]:
    with veth_namespace("m3acl") as created:
        yield created


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory, link: NetnsLink) -> Pki:
    out = tmp_path_factory.mktemp("acl") / "tls"
    users = [a for u in USERS for a in ("--user", u)]
    res = subprocess.run(
        ["bash", str(MAKE_TLS), "--out", str(out), "--world-readable", *users, link.host_ip],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    lines = (out / "credentials.txt").read_text().split()
    passwords = dict(line.split(":", 1) for line in lines)
    assert set(passwords) == set(USERS)
    return Pki(out, passwords)


def _router_settings(
    pki: Pki, endpoint: str, zenoh_config: Path, *, mtls: bool = False
) -> BusSettings:
    """What `m3p2i serve router --zenoh-config FILE` runs with, TLS files from make-tls.sh:
    user/password authentication, or (``mtls``) client certificates instead."""
    return BusSettings(
        mode="router", listen=[endpoint], zenoh_config=zenoh_config, root_ca=pki.ca,
        cert=pki.dir / "router.pem", key=pki.dir / "router-key.pem", mtls=mtls,
        auth_dictionary=None if mtls else pki.dir / "credentials.txt",
    )  # fmt: skip


@pytest.fixture(scope="module")
def endpoint(pki: Pki, link: NetnsLink) -> Iterator[str]:
    """The ACL router's endpoint on the host end of the veth pair."""
    ep = f"tls/{link.host_ip}:{free_tcp_port(link.host_ip)}"
    with Router(_router_settings(pki, ep, ACL_FILE)):
        wait_tcp_listening(link.host_ip, int(ep.rsplit(":", 1)[1]))
        yield ep


def _client(pki: Pki, endpoint: str, user: str, service_id: str = "0") -> BusSettings:
    """A client session of ``user``: make-tls.sh's client config, the test's endpoint."""
    return BusSettings(
        mode="client", connect=[endpoint], root_ca=pki.ca, zenoh_config=pki.client(user),
        robot=ROBOT, service_id=service_id,
    )  # fmt: skip


def _bridge(settings: BusSettings) -> BridgeNode:
    node = BridgeNode(
        open_bus(settings), SimBridge(scenario_bundle("push-pull")),
        BridgeConfig(clock="lockstep", lockstep_wait=0.5), robot=ROBOT,
        service_id=settings.service_id, health_period=0, owns_bus=True,
    )  # fmt: skip
    node.start()
    return node


@pytest.fixture(scope="module")
def bridge(pki: Pki, endpoint: str) -> Iterator[BridgeNode]:
    """A real bridge node, logged in as `bridge`."""
    node = _bridge(_client(pki, endpoint, "bridge"))
    yield node
    node.shutdown()


@pytest.fixture(scope="module")
def operator(pki: Pki, endpoint: str) -> Iterator[Bus]:
    """The operator's session (root namespace): resets and reads the bridge."""
    with open_bus(_client(pki, endpoint, "operator", "acl-test")) as bus:
        yield bus


def _in_namespace(link: NetnsLink, spec: dict[str, object]) -> dict[str, dict[str, object]]:
    """Run tests/deploy/acl_client.py in the namespace; its JSON result per identity."""
    proc = subprocess.run(
        link.exec_argv([sys.executable, str(ACL_CLIENT), json.dumps(spec)]),
        capture_output=True, text=True, timeout=CHILD_TIMEOUT_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _spec(endpoint: str, pki: Pki, identities: list[dict[str, object]]) -> dict[str, object]:
    return {
        "endpoint": endpoint, "ca": str(pki.ca), "robot": ROBOT, "ctrl": CTRL,
        "seconds": 1.5, "identities": identities,
    }  # fmt: skip


def _user(pki: Pki, user: str, *actions: str) -> dict[str, object]:
    return {"name": user, "config": str(pki.client(user)), "actions": list(actions)}


def _status(operator: Bus) -> BridgeStatus:
    return operator.get_one(RK.bridge_status, InfoRequest(), BridgeStatus, timeout=2.0)


def _received(node: BridgeNode) -> int:
    stats = node.bus.stats.get(RK.cmd)
    return stats.received + stats.rejected + stats.dropped


def test_without_or_with_wrong_credentials_refused_at_open(
    pki: Pki, endpoint: str, link: NetnsLink
) -> None:
    guest = str(pki.client("guest"))
    out = _in_namespace(link, _spec(endpoint, pki, [
        {"name": "anonymous"},
        {"name": "wrong-password", "config": guest, "user": "guest", "password": "not-it"},
        {"name": "unknown-user", "user": "intruder", "password": pki.passwords["guest"]},
        {"name": "guest", "config": guest},
    ]))  # fmt: skip
    for name in ("anonymous", "wrong-password", "unknown-user"):
        assert out[name]["opened"] is False, out[name]
    assert out["guest"]["opened"] is True, out["guest"]  # authenticated, though it holds no role


def test_only_the_controller_commands_and_only_the_injector_disturbs(
    pki: Pki, endpoint: str, link: NetnsLink, bridge: BridgeNode, operator: Bus
) -> None:
    # the operator may reset (episode 1): a command of episode 1 for t=0 would drive
    request = ResetRequest(scenario="push-pull", case="middle-corner", seed=0)
    reply = operator.get_one(RK.bridge_reset, request, ResetReply, timeout=5.0)
    assert reply.ok and reply.episode == 1
    assert _status(operator).sim_time == 0.0

    others = [
        _user(pki, "guest", "command", "disturb", "reset", "estop", "listen"),
        _user(pki, "observer", "command", "disturb", "listen"),
        *(_user(pki, u, "command", "disturb") for u in ("bridge", "aip", "worker")),
        _user(pki, "operator", "command", "disturb"),
        _user(pki, "m3p2i", "disturb", "reset", "estop"),
        _user(pki, "disturbance", "command"),
    ]
    out = _in_namespace(link, _spec(endpoint, pki, others))
    for ident in others:
        name = str(ident["name"])
        assert out[name]["opened"], out[name]
        if "command" in ident["actions"]:  # type: ignore[operator]
            assert out[name]["sent"] > 0
        for action in ("disturb", "reset", "estop"):
            if action in ident["actions"]:  # type: ignore[operator]
                assert out[name][action] == [], f"{name} got a reply to {action}: {out[name]}"
    # the bridge republishes its State every 0.5 s while it waits: the observer may read
    # the paced stream, a guest may not
    assert out["observer"]["heard"] > 0 and out["guest"]["heard"] == 0, out
    time.sleep(0.3)
    assert _received(bridge) == 0, "an identity without the right reached the bridge's cmd"
    assert bridge.disturbances == 0
    status = _status(operator)
    assert status.sim_time == 0.0 and status.episode == 1 and status.held_by != "estop"

    # the controller's commands and the injector's disturbance go through
    out = _in_namespace(link, _spec(endpoint, pki, [
        _user(pki, "m3p2i", "command"), _user(pki, "disturbance", "disturb"),
    ]))  # fmt: skip
    assert out["disturbance"]["disturb"] == ["ack:True"], out
    assert wait_for(lambda: _received(bridge) > 0, timeout=2.0)
    assert bridge.bus.stats.get(RK.cmd).received > 0
    assert bridge.disturbances == 1
    assert _status(operator).sim_time > 0.0, "the controller's command stepped the robot"


# -- mutual TLS: identities by certificate common name -------------------------------------


def _client_cert(pki: Pki, cn: str) -> tuple[Path, Path]:
    """A client certificate of common name ``cn`` signed by make-tls.sh's CA."""
    d = pki.dir / "clients"
    d.mkdir(exist_ok=True)
    key, csr, cert, ext = (d / f"{cn}{s}" for s in ("-key.pem", ".csr", ".pem", ".ext"))
    ext.write_text(
        "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        f"extendedKeyUsage=clientAuth\nsubjectAltName=DNS:{cn}\n"
    )
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for argv in (
        ["req", "-new", *ec, "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}"],
        ["x509", "-req", "-in", str(csr), "-CA", str(pki.ca), "-CAkey",
         str(pki.dir / "ca-key.pem"), "-CAcreateserial", "-out", str(cert), "-days", "2",
         "-extfile", str(ext)],
    ):  # fmt: skip
        subprocess.run(["openssl", *argv], check=True, capture_output=True, timeout=30)
    key.chmod(0o644)  # read by the namespace's client, which runs as root too
    return cert, key


def test_identities_by_certificate_common_name(pki: Pki, link: NetnsLink, tmp_path: Path) -> None:
    certs = {cn: _client_cert(pki, cn) for cn in ("bridge.r0", "m3p2i.r0", "guest.r0")}
    acl = access_control(ROBOT, {
        "bridge": Identity(cert_common_names=("bridge.r0",)),
        "m3p2i": Identity(cert_common_names=("m3p2i.r0",)),
    })  # fmt: skip
    config = tmp_path / "router-mtls-acl.json5"
    config.write_text(render_json5({"access_control": acl}))
    ep = f"tls/{link.host_ip}:{free_tcp_port(link.host_ip)}"
    with Router(_router_settings(pki, ep, config, mtls=True)):
        wait_tcp_listening(link.host_ip, int(ep.rsplit(":", 1)[1]))
        cert, key = certs["bridge.r0"]
        node = _bridge(BusSettings(
            mode="client", connect=[ep], root_ca=pki.ca, cert=cert, key=key, mtls=True,
            robot=ROBOT, service_id="mtls",
        ))  # fmt: skip
        try:

            def ident(name: str, cn: str | None) -> dict[str, object]:
                pair = certs[cn] if cn else (None, None)
                return {"name": name, "cert": str(pair[0] or ""), "key": str(pair[1] or ""),
                        "actions": ["command"]}  # fmt: skip

            out = _in_namespace(link, _spec(ep, pki, [
                ident("no-certificate", None), ident("guest", "guest.r0"),
            ]))  # fmt: skip
            assert out["no-certificate"]["opened"] is False, out
            assert out["guest"]["opened"] and out["guest"]["sent"] > 0, out
            time.sleep(0.3)
            assert _received(node) == 0
            out = _in_namespace(link, _spec(ep, pki, [ident("controller", "m3p2i.r0")]))
            assert out["controller"]["opened"], out
            assert wait_for(lambda: _received(node) > 0, timeout=2.0)
        finally:
            node.shutdown()


# -- the whole stack under the ACL ---------------------------------------------------------


@pytest.mark.slow
def test_stack_runs_an_episode_under_the_acl(
    pki: Pki, endpoint: str, link: NetnsLink, bridge: BridgeNode, operator: Bus, tmp_path: Path
) -> None:
    """Every service a `m3p2i serve` process with its role's credentials (client config
    from make-tls.sh); the bridge in the namespace, the rest in the root namespace; the
    operator follows one lock-step episode, lists the stack and injects a disturbance."""
    from m3p2i_aip.services.episode import StackEpisode, follow_episode

    bridge.shutdown()  # the module's bridge gives way to the served one
    robot = "robot0"
    common = ["--mode", "client", "--connect", endpoint, "--robot", robot, "--log-level", "WARNING"]
    services: dict[str, list[str]] = {
        "bridge": ["--scenario", "push-pull", "--clock", "lockstep", "--lockstep-wait", "0.5"],
        "observer": ["--scenario", "push-pull"],
        "aip": ["--scenario", "push-pull"],
        "m3p2i": ["--scenario", "push-pull", "--pace", "lockstep", "--remote", "--threads", "1"],
        "worker": ["--id", "w0", "--threads", "1"],
        "disturbance": ["--scenario", "push-pull"],
    }
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {name: (tmp_path / f"{name}.log").open("wb") for name in services}
    try:
        for name, extra in services.items():
            env = dict(os.environ, M3P2I_ZENOH_CONFIG=str(pki.client(name)),
                       M3P2I_ROOT_CA=str(pki.ca))  # fmt: skip
            argv = [sys.executable, "-m", "m3p2i_aip.cli.main", "serve", name, *common, *extra]
            if name == "bridge":
                argv = link.exec_argv(argv)
            procs[name] = subprocess.Popen(
                argv, env=env, stdout=logs[name], stderr=subprocess.STDOUT, cwd=REPO,
                start_new_session=True,
            )  # fmt: skip
        want = {RK.liveliness(s, "0") for s in services if s != "worker"}
        want |= {RK.liveliness("worker", "w0"), keys.worker_liveliness("default", "w0")}

        def up() -> bool:
            dead = [n for n, p in procs.items() if p.poll() is not None]
            assert not dead, f"exited: {dead}: " + "".join(
                (tmp_path / f"{n}.log").read_text()[-1500:] for n in dead
            )
            return want <= set(operator.liveliness(keys.liveliness_all(), timeout=1.0))

        assert wait_for(up, timeout=90.0), "the stack did not come up"
        result = follow_episode(
            operator, robot, scenario_bundle("push-pull"),
            StackEpisode("middle-corner", 0, timeout=3.0),
        )  # fmt: skip
        assert result["end"] in ("success", "timeout"), result
        assert result["time"] > 0.5, result  # the controller drove it through the ACL
        ack = operator.get_one(
            RK.disturbance_inject,
            Disturbance(robot=robot, kind="stop_obstacle", target="dyn_obstacle"),
            Ack,
            timeout=3.0,
        )
        assert ack.ok, ack.error
        with pytest.raises(NoReplyError):  # the operator itself may not go around the injector
            operator.get_one(
                RK.bridge_disturbance,
                Disturbance(robot=robot, kind="stop_obstacle", target="dyn_obstacle"),
                Ack,
                timeout=1.0,
            )
        assert np.isfinite(result["time"])
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, 15)
        for proc in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                proc.wait(timeout=5)
        for f in logs.values():
            f.close()
