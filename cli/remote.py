"""``m3p2i status`` and ``m3p2i query planner|controller``: a running stack from anywhere.

Both open a Zenoh client session to ``--connect`` (default the embedded
router's tcp/127.0.0.1:7447), so they reach a stack on this machine, in
containers or on another host alike.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from ..schemas import keys
from ..schemas.messages import ControllerState, InfoRequest, PlannerState
from ..services.runtime import (
    BusSettings,
    ConfigError,
    NoReplyError,
    add_bus_arguments,
    open_bus,
    settings_from_args,
)
from .errors import UsageError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def add_remote_args(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")


def client_settings(args: argparse.Namespace) -> BusSettings:
    """Client-mode settings, defaulting to the embedded router's endpoint."""
    if args.mode is None:
        args.mode = "client"
    if not args.connect:
        args.connect = [DEFAULT_ENDPOINT]
    try:
        return settings_from_args(args)
    except ConfigError as err:
        raise UsageError("config", str(err)) from None


def cmd_status(args: argparse.Namespace) -> int:
    """Print the live services (liveliness tokens) as JSON; exit 1 if none."""
    if not args.timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    with open_bus(client_settings(args)) as bus:
        tokens = bus.liveliness(keys.liveliness_all(), timeout=args.timeout)
    services: list[dict[str, Any]] = []
    for token in tokens:
        parts = token.split("/")
        if len(parts) >= 4 and parts[1] == "pool":
            services.append(
                {"token": token, "pool": parts[2], "service": parts[3], "id": parts[-1]}
            )
        elif len(parts) >= 4:
            services.append(
                {"token": token, "robot": parts[1], "service": parts[2], "id": parts[3]}
            )
        else:
            services.append({"token": token})
    print(json.dumps({"services": services}, indent=2))
    return 0 if services else 1


def cmd_query(args: argparse.Namespace) -> int:
    """Print the planner's or the controller's state as JSON."""
    if args.target not in ("planner", "controller"):
        raise UsageError("target", f"unknown target {args.target!r}; known: planner, controller")
    if not args.timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    settings = client_settings(args)
    rk = keys.RobotKeys(settings.robot)
    key, model = (
        (rk.planner_state, PlannerState)
        if args.target == "planner"
        else (rk.controller_state, ControllerState)
    )
    with open_bus(settings) as bus:
        try:
            reply = bus.get_one(key, InfoRequest(), model, timeout=args.timeout)
        except NoReplyError as err:
            print(json.dumps({"error": str(err)}))
            return 1
    print(json.dumps(readable(reply.model_dump()), indent=2))
    return 0


def readable(value: Any) -> Any:
    """A message dump with numpy arrays as lists, for people and jq."""
    if isinstance(value, dict):
        return {k: readable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [readable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
