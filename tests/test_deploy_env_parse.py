"""The settings in deploy/env/*.env (what docker-compose.yml sets) are accepted by the
services' own parsers: bus settings, node options from M3P2I_* variables, validation."""

from __future__ import annotations

from pathlib import Path

import pytest
from m3p2i_aip.cli.errors import UsageError
from m3p2i_aip.cli.serve import _parser
from m3p2i_aip.services import controller_nodes, nodes
from m3p2i_aip.services.runtime import settings_from_args

ENV_DIR = Path(__file__).resolve().parents[1] / "deploy" / "env"
SERVICES = ["bridge", "observer", "aip", "m3p2i", "worker", "disturbance"]


def _read_env(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#") and "=" in line:
            k, v = line.split("=", 1)
            out[k.strip()] = v.strip()
    return out


@pytest.mark.parametrize("service", SERVICES)
def test_env_file_configures_the_service(service, monkeypatch):
    env = _read_env(ENV_DIR / f"{service}.env")
    cfg = Path(__file__).resolve().parents[1] / "deploy" / "zenoh" / "client.json5"
    env["M3P2I_ZENOH_CONFIG"] = str(cfg)  # the image's path, on this checkout
    for k in list(env):
        monkeypatch.setenv(k, env[k])
    args = _parser(service, env).parse_args([])
    settings = settings_from_args(args)
    assert settings.mode == "client" and settings.connect == ["tcp/router:7447"]
    if service == "bridge":
        assert args.clock == env["M3P2I_CLOCK"] and args.scenario == env["M3P2I_SCENARIO"]
    if service == "m3p2i":
        assert args.pace == env["M3P2I_CLOCK"] and args.pool == env["M3P2I_POOL"]
    if service in ("m3p2i", "worker"):
        assert service in controller_nodes.NODE_FACTORIES
    else:
        nodes.validate_node_args(service, args)


def test_bad_env_value_names_the_variable():
    with pytest.raises(UsageError, match="M3P2I_CLOCK"):
        _parser("bridge", {"M3P2I_CLOCK": "sometimes"})
    with pytest.raises(UsageError, match="M3P2I_STATE_RATE"):
        _parser("bridge", {"M3P2I_STATE_RATE": "fast"})
