"""Protected by default beyond loopback (services/runtime/config.py:exposure_problem): a
router that listens beyond this host needs TLS and a login, or the user's own Zenoh
config, or ``--insecure``."""

from __future__ import annotations

from pathlib import Path

import pytest
from m3p2i_aip.services.runtime.config import BusSettings, exposure_problem, is_loopback


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447", True),
        ("tcp/localhost:7447", True),
        ("tcp/[::1]:7447", True),
        ("tls/127.0.0.1:7447", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/10.0.0.5:7447", False),
        ("tcp/robot-host:7447", False),
        ("udp/192.168.1.2:7447", False),
    ],
)
def test_loopback_is_this_host_only(endpoint: str, loopback: bool) -> None:
    assert is_loopback(endpoint) is loopback


def _settings(tmp_path: Path, *listen: str, **fields: object) -> BusSettings:
    return BusSettings(mode="router", listen=list(listen), **fields)  # type: ignore[arg-type]


def test_beyond_loopback_needs_tls_and_a_login(tmp_path: Path) -> None:
    pem = tmp_path / "x.pem"
    pem.write_text("not read here")
    creds = tmp_path / "credentials.txt"
    creds.write_text("bridge:secret\n")
    assert exposure_problem(_settings(tmp_path, "tcp/127.0.0.1:7447")) is None
    plain = exposure_problem(_settings(tmp_path, "tcp/127.0.0.1:7447", "tcp/0.0.0.0:7447"))
    assert plain is not None and "tcp/0.0.0.0:7447" in plain and "without TLS" in plain
    tls = {"cert": pem, "key": pem}
    no_login = exposure_problem(_settings(tmp_path, "tls/0.0.0.0:7447", **tls))
    assert no_login is not None and "no login" in no_login
    assert (
        exposure_problem(_settings(tmp_path, "tls/0.0.0.0:7447", auth_dictionary=creds, **tls))
        is None
    )
    assert (
        exposure_problem(_settings(tmp_path, "tls/0.0.0.0:7447", mtls=True, root_ca=pem, **tls))
        is None
    )
    native = tmp_path / "zenoh.json5"
    native.write_text("{}")
    assert exposure_problem(_settings(tmp_path, "tcp/0.0.0.0:7447", zenoh_config=native)) is None
