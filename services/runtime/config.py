"""Deployment settings of a service's bus session (pydantic-settings).

Sources, highest priority first:

1. CLI overrides (:func:`add_bus_arguments` + :func:`settings_from_args`, or
   the ``overrides`` mapping of :func:`load_settings`);
2. environment variables ``M3P2I_<FIELD>``, e.g. ``M3P2I_MODE=client``,
   ``M3P2I_CONNECT=tcp/10.0.0.2:7447,tcp/10.0.0.3:7447`` (comma lists),
   ``M3P2I_LISTEN``, ``M3P2I_ROBOT``, ``M3P2I_SERVICE_ID``, ``M3P2I_CONFIG``;
3. a JSON5/JSON settings file (``config_file`` / ``--config`` / ``M3P2I_CONFIG``)
   holding the same field names;
4. defaults: peer mode, no endpoints, multicast scouting off.

Invalid values raise :class:`ConfigError` naming the field and its env var.
:func:`to_zenoh_config` turns the settings into a ``zenoh.Config``.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Final, Literal

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from ...schemas.keys import validate_name
from .json5 import load_json5

__all__ = [
    "ENV_PREFIX",
    "BusSettings",
    "ConfigError",
    "add_bus_arguments",
    "add_insecure_argument",
    "check_environment",
    "exposure_problem",
    "exposure_refusal",
    "is_loopback",
    "load_settings",
    "settings_from_args",
    "to_zenoh_config",
]

ENV_PREFIX: Final[str] = "M3P2I_"
_ENDPOINT_RE: Final[re.Pattern[str]] = re.compile(
    r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial|vsock)/\S+$"
)

Endpoints = Annotated[list[str], NoDecode]


class ConfigError(ValueError):
    """Settings could not be read or are invalid; the message names the field."""


class _Json5FileSource(PydanticBaseSettingsSource):
    """Lowest-priority source: the settings file named by ``config_file``."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        """Unused: the whole file is returned by :meth:`__call__`."""
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        path = self.current_state.get("config_file")
        if not path:
            return {}
        try:
            data = load_json5(path)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"config_file {str(path)!r}: {exc}") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"config_file {str(path)!r}: must hold a JSON object")
        return data


class BusSettings(BaseSettings):
    """Bus session settings of one service.

    Attributes:
        transport: ``zenoh`` for deployment, ``memory`` for in-process tests.
        mode: Zenoh session mode: ``peer``, ``client`` or ``router``.
        connect: endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
        listen: endpoints to listen on, e.g. ``tcp/0.0.0.0:7447``.
        multicast_scouting: Zenoh multicast scouting (off: fails in containers/CI).
        root_ca: CA certificate (PEM) that signed the TLS peers' certificates.
        cert, key: this node's TLS certificate and private key (PEM); used to
            listen on ``tls/`` endpoints, and to connect when ``mtls`` is on.
        mtls: require and present client certificates.
        user, password: user/password authentication (``transport/auth/usrpwd``).
        auth_dictionary: router side: file of ``user:password`` lines.
        zenoh_config: a native Zenoh JSON5 config used as the base.
        config_file: this settings file (JSON5/JSON), lowest-priority source.
        robot: robot namespace of the service.
        service_id: instance id of the service (liveliness, health).
    """

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, extra="forbid", validate_default=True, case_sensitive=False
    )

    transport: Literal["zenoh", "memory"] = "zenoh"
    mode: Literal["peer", "client", "router"] = "peer"
    connect: Endpoints = Field(default_factory=list)
    listen: Endpoints = Field(default_factory=list)
    multicast_scouting: bool = False
    root_ca: Path | None = None
    cert: Path | None = None
    key: Path | None = None
    mtls: bool = False
    user: str | None = None
    password: SecretStr | None = None
    auth_dictionary: Path | None = None
    zenoh_config: Path | None = None
    config_file: Path | None = None
    robot: str = "robot0"
    service_id: str = "0"

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """CLI/init overrides > environment > settings file > defaults."""
        return (init_settings, env_settings, _Json5FileSource(settings_cls))

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _split_endpoints(cls, value: Any) -> Any:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @field_validator("connect", "listen")
    @classmethod
    def _check_endpoints(cls, value: list[str]) -> list[str]:
        for endpoint in value:
            if not _ENDPOINT_RE.match(endpoint):
                raise ValueError(
                    f"endpoint {endpoint!r} must look like <protocol>/<address>, "
                    "e.g. tcp/127.0.0.1:7447"
                )
        return value

    @field_validator("robot", "service_id")
    @classmethod
    def _check_name(cls, value: str) -> str:
        return validate_name(value)

    @field_validator("root_ca", "cert", "key", "auth_dictionary", "zenoh_config")
    @classmethod
    def _check_file(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"file {str(value)!r} does not exist")
        return value

    @model_validator(mode="after")
    def _check_pairs(self) -> BusSettings:
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password must be given together")
        if (self.cert is None) != (self.key is None):
            raise ValueError("cert and key must be given together")
        if self.mtls and (self.cert is None or self.root_ca is None):
            raise ValueError("mtls needs cert, key and root_ca")
        return self

    @property
    def uses_tls(self) -> bool:
        """Whether any endpoint is a ``tls/`` or ``quic/`` endpoint."""
        return any(e.startswith(("tls/", "quic/")) for e in (*self.connect, *self.listen))


#: What a listen beyond loopback needs, named in its refusal.
_PROTECT_HINT = (
    "listen on tls/ with a login (M3P2I_CERT, M3P2I_KEY and M3P2I_AUTH_DICTIONARY, or "
    "M3P2I_ZENOH_CONFIG; certificates from deploy/make-tls.sh, roles from `m3p2i acl`, "
    "compose: docker-compose.tls.yml), or say --insecure"
)


def _endpoint_host(endpoint: str) -> str:
    """The host of ``proto/host:port`` (``[v6]`` unbracketed)."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` listens on this host only (127.0.0.0/8, ::1, localhost)."""
    host = _endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to any interface
        return False


def exposure_problem(settings: BusSettings) -> str | None:
    """Why ``settings``' listen endpoints let anyone on the network in, or None: a
    listen beyond loopback needs TLS and a login (a user/password dictionary or client
    certificates), or a native Zenoh config of the user's (whose access control this
    package does not read). Protected by default, as Redis's protected mode is."""
    if settings.zenoh_config is not None:
        return None
    login = settings.auth_dictionary is not None or settings.mtls
    for endpoint in settings.listen:
        if is_loopback(endpoint):
            continue
        if not endpoint.startswith(("tls/", "quic/")):
            return (
                f"{endpoint} is beyond loopback without TLS: anyone who reaches it can "
                "command the robot"
            )
        if not login:
            return f"{endpoint} has TLS but no login: anyone with the CA can command the robot"
    return None


def add_insecure_argument(parser: argparse.ArgumentParser) -> None:
    """``--insecure``: the one way past :func:`exposure_refusal`."""
    parser.add_argument(
        "--insecure", action="store_true",
        help="listen beyond loopback without TLS and a login (anyone who reaches the port "
        "can command the robot)",
    )  # fmt: skip


def exposure_refusal(
    settings: BusSettings, insecure: bool, log: logging.Logger | logging.LoggerAdapter[Any]
) -> str | None:
    """Why a router of ``settings`` must not start (:func:`exposure_problem` and what to do
    instead), or None: protected, or ``insecure`` (then the problem is logged once)."""
    exposed = exposure_problem(settings)
    if exposed is None:
        return None
    if not insecure:
        return f"{exposed}; {_PROTECT_HINT}"
    log.warning("--insecure: %s", exposed)
    return None


def _config_error(exc: ValidationError) -> ConfigError:
    parts = []
    for err in exc.errors():
        field = ".".join(str(p) for p in err["loc"]) or "settings"
        if err["type"] == "extra_forbidden":  # only a settings file can hold one
            known = ", ".join(BusSettings.model_fields)
            parts.append(f"{field}: unknown setting in the config file (known: {known})")
            continue
        env = f" (env {ENV_PREFIX}{field.upper()})" if err["loc"] else ""
        parts.append(f"{field}{env}: {err['msg']}")
    return ConfigError("invalid bus settings: " + "; ".join(parts))


def check_environment() -> BusSettings:
    """The bus settings of the ``M3P2I_*`` environment and of the file ``M3P2I_CONFIG``
    names, without a command's flags; :class:`ConfigError` naming the field and its
    variable for a bad one.

    Every command checks them at start, a value a flag would override included, so
    that a bad one stops it at once (exit 2) instead of a child of ``m3p2i up`` or a
    later session failing on it.
    """
    return load_settings()


def load_settings(
    config_file: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> BusSettings:
    """Read settings from overrides > ``M3P2I_*`` env > file > defaults.

    Args:
        config_file: JSON5/JSON settings file (else ``M3P2I_CONFIG`` or
            ``M3P2I_CONFIG_FILE`` if set).
        overrides: field values that win over every other source (e.g. CLI flags).

    Raises:
        ConfigError: a value is invalid or the file cannot be read.
    """
    values = dict(overrides or {})
    if config_file is None:
        config_file = os.environ.get(f"{ENV_PREFIX}CONFIG") or None
    if config_file is not None:
        values.setdefault("config_file", Path(config_file))
    try:
        return BusSettings(**values)
    except ValidationError as exc:
        raise _config_error(exc) from exc


def add_bus_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the shared ``--config --mode --connect --listen --robot --id`` flags.

    ``--connect`` and ``--listen`` repeat or take comma lists. Unset flags do
    not override env or file values.
    """
    group = parser.add_argument_group("bus")
    group.add_argument("--config", dest="config_file", help="JSON5/JSON settings file")
    group.add_argument("--transport", choices=["zenoh", "memory"])
    group.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    group.add_argument("--connect", action="append", help="endpoint(s) to connect to")
    group.add_argument("--listen", action="append", help="endpoint(s) to listen on")
    group.add_argument("--robot", help="robot namespace")
    group.add_argument("--id", dest="service_id", help="service instance id")
    group.add_argument("--zenoh-config", dest="zenoh_config", help="native Zenoh JSON5 config")
    group.add_argument(
        "--multicast-scouting",
        dest="multicast_scouting",
        action="store_true",
        default=None,
        help="enable Zenoh multicast scouting (off by default)",
    )
    return parser


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    """Build settings from parsed :func:`add_bus_arguments` flags (plus env and file)."""
    fields = (
        "config_file", "transport", "mode", "connect", "listen", "robot", "service_id",
        "zenoh_config", "multicast_scouting",
    )  # fmt: skip
    overrides: dict[str, Any] = {}
    for name in fields:
        value = getattr(args, name, None)
        if value is None:
            continue
        if name in ("connect", "listen"):
            value = [p.strip() for item in value for p in item.split(",") if p.strip()]
        overrides[name] = value
    return load_settings(overrides=overrides)


#: Batches the transmit queue of the control stream's priority holds per link.
REAL_TIME_QUEUE = 16


def to_zenoh_config(settings: BusSettings, *, mode: str | None = None) -> Any:
    """Build a ``zenoh.Config`` from the settings.

    Args:
        settings: the bus settings.
        mode: override of ``settings.mode`` (the router uses ``"router"``).

    Returns:
        A ``zenoh.Config`` with mode, endpoints, scouting, TLS and auth set on top
        of ``settings.zenoh_config`` (if any).
    """
    import zenoh

    conf = (
        zenoh.Config.from_file(str(settings.zenoh_config))
        if settings.zenoh_config
        else (zenoh.Config())
    )

    def put(path: str, value: Any) -> None:
        conf.insert_json5(path, json.dumps(value))

    put("mode", mode or settings.mode)
    put("connect/endpoints", settings.connect)
    put("listen/endpoints", settings.listen)
    put("scouting/multicast/enabled", settings.multicast_scouting)
    # the control stream's priority (States, Commands): Zenoh queues 2 batches of it per
    # link, and a message waits 1 ms for room before it is dropped, so a sender whose
    # transmit thread the host holds up for a few ms loses States (a recording of a
    # test run under full load missed one); 16 batches hold 0.16 s of a 100 Hz stream
    put("transport/link/tx/queue/size/real_time", REAL_TIME_QUEUE)
    if settings.root_ca is not None:
        put("transport/link/tls/root_ca_certificate", str(settings.root_ca))
    if settings.cert is not None and settings.key is not None:
        put("transport/link/tls/listen_certificate", str(settings.cert))
        put("transport/link/tls/listen_private_key", str(settings.key))
        if settings.mtls:
            put("transport/link/tls/enable_mtls", True)
            put("transport/link/tls/connect_certificate", str(settings.cert))
            put("transport/link/tls/connect_private_key", str(settings.key))
    if settings.user is not None and settings.password is not None:
        put("transport/auth/usrpwd/user", settings.user)
        put("transport/auth/usrpwd/password", settings.password.get_secret_value())
    if settings.auth_dictionary is not None:
        put("transport/auth/usrpwd/dictionary_file", str(settings.auth_dictionary))
    return conf
