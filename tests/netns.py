"""Network helpers for the deployment tests: free ports, Zenoh configs, network namespaces.

`zenoh_config()` loads one of the deploy/zenoh/*.json5 files and overrides keys
(endpoints rewritten to loopback, certificate paths, timeouts), and
`exchange_put_get()` proves that two open sessions reach each other.

`veth_namespace()` builds a private two-host network on one machine: a fresh
network namespace joined to the root namespace by a veth pair whose ends get the
two usable addresses of a private /30 (10.201.x.y). Everything it creates is
removed on exit, also when the body raises, so a failed test leaves no links or
namespaces behind. Needs root and iproute2 (`ip`); `netns_unavailable()` says why
not when they are missing, for use in `pytest.mark.skipif`.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from threading import Event, Lock
from typing import Any

import zenoh

__all__ = [
    "DEPLOY_ZENOH",
    "IP_TIMEOUT_S",
    "NetnsLink",
    "exchange_put_get",
    "free_tcp_port",
    "ip",
    "netns_unavailable",
    "veth_namespace",
    "wait_tcp_listening",
    "zenoh_config",
]

DEPLOY_ZENOH = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
"""Folder of the deployment's Zenoh json5 configs."""

IP_TIMEOUT_S = 10.0
"""Timeout (seconds) of each `ip` command."""

_SUBNET_BASE = ipaddress.IPv4Network("10.201.0.0/16")
_TRIES = 16


@dataclass(frozen=True)
class NetnsLink:
    """A namespace and the veth pair that joins it to the root namespace."""

    ns: str
    """Name of the network namespace (for `ip netns exec <ns> ...`)."""
    host_ip: str
    """Address of the root-namespace end of the veth pair."""
    ns_ip: str
    """Address of the namespace end of the veth pair."""
    host_if: str
    ns_if: str
    prefixlen: int = 30

    def __iter__(self) -> Iterator[str]:
        """Unpack as `(ns, host_ip, ns_ip)`."""
        return iter((self.ns, self.host_ip, self.ns_ip))

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        """`argv` prefixed so that it runs inside the namespace."""
        return ["ip", "netns", "exec", self.ns, *argv]


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run `ip ARGS...` with a timeout; raise `CalledProcessError` if `check` and it fails."""
    return subprocess.run(
        ["ip", *args],
        check=check,
        capture_output=True,
        text=True,
        timeout=IP_TIMEOUT_S,
    )


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    try:
        res = ip("netns", "list", check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns list` failed: {exc}"
    if res.returncode != 0:
        return f"`ip netns list` failed: {res.stderr.strip()}"
    return None


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on `host` a moment ago (bind to port 0, read, close)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def wait_tcp_listening(host: str, port: int, timeout_s: float = 5.0) -> None:
    """Block until something accepts TCP connections on `host:port`, else `TimeoutError`."""
    deadline = time.monotonic() + timeout_s
    last: OSError | None = None
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError as exc:
            last = exc
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {host}:{port} after {timeout_s} s: {last}")


def _used_ipv4_networks() -> list[ipaddress.IPv4Network]:
    res = ip("-o", "-4", "addr", "show", check=False)
    nets: list[ipaddress.IPv4Network] = []
    for line in res.stdout.splitlines():
        fields = line.split()
        if "inet" in fields:
            cidr = fields[fields.index("inet") + 1]
            nets.append(ipaddress.IPv4Interface(cidr).network)
    return nets


def _pick_subnet() -> ipaddress.IPv4Network:
    """A random /30 of 10.201.0.0/16 that overlaps no address of the root namespace."""
    used = _used_ipv4_networks()
    for _ in range(_TRIES):
        index = secrets.randbelow(2 ** (30 - _SUBNET_BASE.prefixlen))
        subnet = ipaddress.IPv4Network((int(_SUBNET_BASE.network_address) + 4 * index, 30))
        if not any(subnet.overlaps(net) for net in used):
            return subnet
    raise RuntimeError(f"no free /30 in {_SUBNET_BASE} after {_TRIES} tries")


def _teardown(ns: str, host_if: str) -> None:
    # Deleting the namespace destroys its veth end, and with it the peer, but
    # asynchronously: delete the host end explicitly too. Both may be gone.
    with suppress(OSError, subprocess.TimeoutExpired):
        ip("link", "del", host_if, check=False)
    with suppress(OSError, subprocess.TimeoutExpired):
        ip("netns", "del", ns, check=False)


@contextmanager
def veth_namespace(prefix: str = "m3p2i") -> Iterator[NetnsLink]:
    """Create a namespace joined to the root namespace by a veth pair on a private /30.

    Yields a `NetnsLink` (unpacks as `(ns, host_ip, ns_ip)`). The namespace gets
    its loopback up; both veth ends are up and addressed. Everything is deleted
    on exit, whether the body returned or raised.
    """
    token = secrets.token_hex(3)
    ns = f"{prefix}-{os.getpid()}-{token}"
    # Interface names are limited to 15 characters.
    host_if = f"m3h{token}"
    ns_if = f"m3n{token}"
    subnet = _pick_subnet()
    host_addr, ns_addr = (str(a) for a in subnet.hosts())
    link = NetnsLink(ns=ns, host_ip=host_addr, ns_ip=ns_addr, host_if=host_if, ns_if=ns_if)
    try:
        ip("netns", "add", ns)
        ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        ip("link", "set", ns_if, "netns", ns)
        ip("addr", "add", f"{host_addr}/{subnet.prefixlen}", "dev", host_if)
        ip("link", "set", host_if, "up")
        ip("-n", ns, "addr", "add", f"{ns_addr}/{subnet.prefixlen}", "dev", ns_if)
        ip("-n", ns, "link", "set", ns_if, "up")
        ip("-n", ns, "link", "set", "lo", "up")
        yield link
    finally:
        _teardown(ns, host_if)


def zenoh_config(path: Path | str, overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """Load a json5 Zenoh config file, then set each `key/path: value` of `overrides`.

    Values are Python objects, written into the config as JSON (for example
    `{"listen/endpoints": ["tcp/127.0.0.1:7447"]}`).
    """
    conf = zenoh.Config.from_file(str(path))
    for key, value in (overrides or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def exchange_put_get(
    server: zenoh.Session,
    client: zenoh.Session,
    key: str,
    payload: bytes = b"ping",
    timeout_s: float = 5.0,
) -> tuple[bytes, bytes]:
    """Send `payload` from `client` to a subscriber on `server`, then query `server` back.

    `server` declares a subscriber on `key` and a queryable on `key/echo`; `client`
    puts until the subscriber has the sample (declarations take a moment to
    propagate), then gets `key/echo`. Returns (sample payload seen by the server,
    reply payload seen by the client). Raises `TimeoutError` past `timeout_s`.
    """
    got = Event()
    lock = Lock()
    received: list[bytes] = []

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            received.append(sample.payload.to_bytes())
        got.set()

    def on_query(query: zenoh.Query) -> None:
        with lock:
            last = received[-1] if received else b""
        query.reply(query.key_expr, b"echo:" + last)

    deadline = time.monotonic() + timeout_s
    sub = server.declare_subscriber(key, on_sample)
    qbl = server.declare_queryable(f"{key}/echo", on_query)
    try:
        while not got.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no sample on {key!r} within {timeout_s} s")
            client.put(key, payload)
            got.wait(min(0.1, remaining))
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no reply on {key}/echo within {timeout_s} s")
            for reply in client.get(f"{key}/echo", timeout=remaining):
                if reply.ok is not None:
                    with lock:
                        return received[0], reply.ok.payload.to_bytes()
            time.sleep(0.05)
    finally:
        qbl.undeclare()
        sub.undeclare()
