"""Router access control of one robot namespace: which identity may do what on the bus.

Zenoh checks every message that passes through a router against the router's
``access_control`` block (rules, subjects, policies). :func:`access_control`
builds that block for the stack of robot ``<robot>``: default deny, and one
subject per role, allowed exactly the message types and key expressions its
service uses (:func:`role_grants`, read from the services' code):

================  ===========================================================
role              what it may do (keys under ``m3p2i/<robot>/``)
================  ===========================================================
``bridge``        put ``state``, ``state/paced``, ``disturbance``; take ``cmd``; answer
                  ``bridge/{reset,disturbance,estop,status}``; watch the
                  controllers' liveliness
``m3p2i``         put ``cmd`` (the only role that may); take ``state``,
                  ``plan``, ``cmd``; answer ``controller/{state,config}``;
                  query and watch the pool's workers
``observer``      take ``state/paced``; put ``observation``
``aip``           take ``observation``; put ``plan``; answer ``planner/state``
``worker``        answer ``m3p2i/pool/<pool>/worker/*``
``disturbance``   take ``state/paced``, ``observation``; answer
                  ``disturbance/inject``; query ``bridge/disturbance`` (the
                  only role that may)
``operator``      the CLI and ``up``'s follower: take ``state``, ``state/paced``,
                  ``observation``, ``plan``, ``disturbance``, ``health/**``;
                  query the info queryables, ``bridge/{reset,estop,status}``
                  and ``disturbance/inject``; list every liveliness token
================  ===========================================================

Every service role also puts its own ``health/<service>/*``, declares its own
liveliness token ``@m3p2i/<robot>/<service>/*`` and lists those tokens (a
service checks at start that no other instance of its id is live; its
container's healthcheck asks for them, and may read its own Health).

How a grant becomes Zenoh rules (checked with eclipse-zenoh 1.10, tests in
tests/deploy/test_deploy_acl.py). Flows are seen from the router: ``ingress``
is what a client sends it, ``egress`` what it sends a client.

- publish: ``put`` ingress, and ``declare_subscriber`` egress for the
  subscriptions that match its keys: a declared Zenoh publisher sends only
  when it knows of a matching subscriber, so without the router telling it
  about them it sends nothing (a wildcard subscription, e.g. the operator's
  ``health/**``, is told only by a rule that includes its key expression);
- subscribe: ``declare_subscriber`` ingress and ``put`` egress;
- answer (queryable): ``declare_queryable`` and ``reply`` ingress, ``query``
  egress;
- query: ``query`` ingress and ``reply`` egress. The query is the gate: a
  client allowed to send a query but not to get the reply still reaches the
  queryable (its effect happens), so nobody gets ``query`` ingress on a key
  it must not act on;
- liveliness: ``liveliness_token`` ingress to declare one;
  ``declare_liveliness_subscriber`` (watch) or ``liveliness_query`` (list)
  ingress, with ``liveliness_token`` egress, to see others'. Wildcards never
  match the verbatim chunk ``@m3p2i``, so these rules name it.

A rule's key expression must include the message's (a subscription on
``m3p2i/r/**`` is not allowed by a rule on ``m3p2i/r/state``), and a query on
``@m3p2i/**`` (``m3p2i status``) needs a rule on ``@m3p2i/**``.

Identities: each role is matched by Zenoh usernames (``transport/auth/usrpwd``)
and/or TLS certificate common names (``cert_common_names``, with mutual TLS).
They go into separate subjects, so either identifies the role (inside one Zenoh
subject the lists are ANDed). One identity may hold only one role: a user
shared by every service would get the union of their rights, the controller's
``cmd`` included.

The access control only sees what passes through the router: services must
be clients of it (``mode: client``), not peers linked to each other directly.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from ...schemas.keys import LIVELINESS_ROOT, ROOT, RobotKeys, validate_name
from .keyexpr import intersects

__all__ = [
    "OPERATOR",
    "ROLES",
    "AclError",
    "Grant",
    "Identity",
    "access_control",
    "default_identities",
    "grants_table",
    "render_json5",
    "role_grants",
    "router_config",
]

#: The role of the command-line tools (status, query, estop, health) and of ``up``'s
#: episode follower: reads the stack, resets and stops the robot, never commands it.
OPERATOR: Final[str] = "operator"
#: Every role, in the order of the generated rules (the services, then the operator).
ROLES: Final[tuple[str, ...]] = (
    "bridge", "m3p2i", "observer", "aip", "worker", "disturbance", OPERATOR,
)  # fmt: skip
_IDENTITY_RE: Final[re.Pattern[str]] = re.compile(r"^[^\s:]{1,128}$")
_CN_RE: Final[re.Pattern[str]] = re.compile(r"^\S(?:.{0,126}\S)?$")


class AclError(ValueError):
    """An access-control request that cannot be built (the message names the field)."""


@dataclass(frozen=True)
class Grant:
    """What one role may do, as key expressions.

    publishes: keys it puts; subscribes: key expressions it subscribes;
    answers: keys of its queryables; queries: keys it queries; tokens: its
    liveliness tokens; watches: liveliness key expressions it subscribes to;
    lists: liveliness key expressions it queries.
    """

    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watches: tuple[str, ...] = ()
    lists: tuple[str, ...] = ()


@dataclass(frozen=True)
class Identity:
    """Who holds a role: Zenoh usernames and/or TLS certificate common names."""

    usernames: tuple[str, ...] = ()
    cert_common_names: tuple[str, ...] = ()

    @property
    def empty(self) -> bool:
        """Whether it names nobody."""
        return not self.usernames and not self.cert_common_names


@dataclass(frozen=True)
class _Rule:
    kind: str
    messages: tuple[str, ...]
    flow: str
    keys: tuple[str, ...] = field(default=())


def role_grants(robot: str, pool: str = "default") -> dict[str, Grant]:
    """What each role of robot ``robot``'s stack may do (pool ``pool`` for the workers).

    Raises:
        AclError: ``robot`` or ``pool`` is not a valid name.
    """
    try:
        rk = RobotKeys(robot)
        validate_name(pool, "pool")
    except ValueError as exc:
        raise AclError(str(exc)) from None
    workers = f"{ROOT}/pool/{pool}/worker/*"
    worker_tokens = f"{LIVELINESS_ROOT}/pool/{pool}/worker/*"

    def service(name: str, **grant: tuple[str, ...]) -> Grant:
        own_token = f"{LIVELINESS_ROOT}/{robot}/{name}/*"
        own_health = f"{rk.prefix}/health/{name}/*"
        extra_tokens = grant.pop("tokens", ())
        return Grant(
            publishes=(*grant.pop("publishes", ()), own_health),
            subscribes=(*grant.pop("subscribes", ()), own_health),
            tokens=(own_token, *extra_tokens),
            lists=(own_token, *extra_tokens),
            **grant,
        )

    return {
        "bridge": service(
            "bridge",
            publishes=(rk.state, rk.state_paced, rk.disturbance),
            subscribes=(rk.cmd,),
            answers=(rk.bridge_reset, rk.bridge_disturbance, rk.bridge_estop, rk.bridge_status),
            watches=(rk.liveliness_service("m3p2i"),),
        ),
        "m3p2i": service(
            "m3p2i",
            publishes=(rk.cmd,),
            # its own key too: it notices (and reports) another controller's commands
            subscribes=(rk.state, rk.plan, rk.cmd),
            answers=(rk.controller_state, rk.controller_config),
            queries=(workers,),
            watches=(worker_tokens,),
        ),
        "observer": service("observer", publishes=(rk.observation,), subscribes=(rk.state_paced,)),
        "aip": service(
            "aip",
            publishes=(rk.plan,),
            subscribes=(rk.observation,),
            answers=(rk.planner_state,),
        ),
        "worker": service("worker", answers=(workers,), tokens=(worker_tokens,)),
        "disturbance": service(
            "disturbance",
            subscribes=(rk.state_paced, rk.observation),
            answers=(rk.disturbance_inject,),
            queries=(rk.bridge_disturbance,),
        ),
        OPERATOR: Grant(
            subscribes=(
                rk.state,
                rk.state_paced,
                rk.observation,
                rk.plan,
                rk.disturbance,
                rk.health_all,
            ),
            queries=(
                rk.planner_state,
                rk.controller_state,
                rk.controller_config,
                rk.bridge_reset,
                rk.bridge_estop,
                rk.bridge_status,
                rk.disturbance_inject,
            ),  # fmt: skip
            lists=(f"{LIVELINESS_ROOT}/**",),
        ),
    }


def _rules(grant: Grant, subscriptions: Iterable[str]) -> list[_Rule]:
    """The Zenoh rules of one grant (see the module docstring), empty ones left out.

    ``subscriptions``: every key expression a role may subscribe; the publisher
    is told of those that match what it publishes (a wildcard subscription's
    declaration is allowed only by a rule that includes its key expression).
    """
    seen = (*grant.watches, *grant.lists)
    told = [*grant.publishes]
    told += [s for s in subscriptions if any(intersects(s, p) for p in grant.publishes)]
    rules = [
        _Rule("put", ("put",), "ingress", grant.publishes),
        _Rule("put-subscribers", ("declare_subscriber",), "egress", tuple(dict.fromkeys(told))),
        _Rule("subscribe", ("declare_subscriber",), "ingress", grant.subscribes),
        _Rule("receive", ("put",), "egress", grant.subscribes),
        _Rule("answer", ("declare_queryable", "reply"), "ingress", grant.answers),
        _Rule("answer-queries", ("query",), "egress", grant.answers),
        _Rule("query", ("query",), "ingress", grant.queries),
        _Rule("query-replies", ("reply",), "egress", grant.queries),
        _Rule("token", ("liveliness_token",), "ingress", grant.tokens),
        _Rule("watch", ("declare_liveliness_subscriber",), "ingress", grant.watches),
        _Rule("list", ("liveliness_query",), "ingress", grant.lists),
        _Rule("see-tokens", ("liveliness_token",), "egress", tuple(dict.fromkeys(seen))),
    ]
    return [r for r in rules if r.keys]


def default_identities(roles: Iterable[str] = ROLES) -> dict[str, Identity]:
    """Each role held by the user of its own name (``bridge``, ``m3p2i``, ...), the
    names ``deploy/make-tls.sh --user ROLE`` makes passwords for."""
    return {role: Identity(usernames=(role,)) for role in roles}


def _check_identities(identities: Mapping[str, Identity]) -> None:
    unknown = sorted(set(identities) - set(ROLES))
    if unknown:
        raise AclError(f"role: unknown role(s) {', '.join(unknown)}; known: {', '.join(ROLES)}")
    holder: dict[tuple[str, str], str] = {}
    for role, ident in identities.items():
        for kind, names, pattern in (
            ("username", ident.usernames, _IDENTITY_RE),
            ("cert common name", ident.cert_common_names, _CN_RE),
        ):
            for name in names:
                if not isinstance(name, str) or not pattern.match(name):
                    raise AclError(f"{role}: invalid {kind} {name!r}")
                other = holder.setdefault((kind, name), role)
                if other != role:
                    raise AclError(
                        f"{role}: {kind} {name!r} already holds role {other!r}; give each role "
                        "its own identity (one holding both would get both roles' rights)"
                    )


def access_control(
    robot: str,
    identities: Mapping[str, Identity] | None = None,
    *,
    pool: str = "default",
) -> dict[str, Any]:
    """The ``access_control`` block of a router for robot ``robot``'s stack.

    Args:
        robot: robot namespace (``m3p2i/<robot>/``).
        identities: role -> who holds it (default :func:`default_identities`);
            a role left out, or with an empty identity, gets no rights at all.
        pool: rollout worker pool of the controller and the workers.

    Returns:
        A JSON-able dict: ``enabled``, ``default_permission: "deny"``, ``rules``,
        ``subjects``, ``policies``.

    Raises:
        AclError: an unknown role, an invalid or shared identity, no role held.
    """
    idents = dict(default_identities() if identities is None else identities)
    _check_identities(idents)
    grants = role_grants(robot, pool)
    subscriptions = [k for g in grants.values() for k in g.subscribes]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in ROLES:
        ident = idents.get(role)
        if ident is None or ident.empty:
            continue
        rule_ids = []
        for rule in _rules(grants[role], subscriptions):
            rule_id = f"{role}:{rule.kind}"
            rule_ids.append(rule_id)
            rules.append({
                "id": rule_id, "permission": "allow", "flows": [rule.flow],
                "messages": list(rule.messages), "key_exprs": list(rule.keys),
            })  # fmt: skip
        subject_ids = []
        if ident.usernames:
            subject_ids.append(f"{role}:users")
            subjects.append({"id": f"{role}:users", "usernames": list(ident.usernames)})
        if ident.cert_common_names:
            subject_ids.append(f"{role}:certs")
            subjects.append(
                {"id": f"{role}:certs", "cert_common_names": list(ident.cert_common_names)}
            )
        policies.append({"id": role, "rules": rule_ids, "subjects": subject_ids})
    if not policies:
        # Zenoh refuses empty lists (and the router would then not start)
        raise AclError("identities: no role is held by anyone")
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(base: Mapping[str, Any] | None, acl: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` (a router's Zenoh config, e.g. deploy/zenoh/router-tls-auth.json5) with
    ``acl`` as its ``access_control`` block; without a base, that block alone (a Zenoh
    config to which ``m3p2i serve router`` adds endpoints, TLS and auth settings)."""
    config = dict(base or {})
    config["access_control"] = dict(acl)
    return config


def _dump(value: Any, level: int = 0, width: int = 100) -> str:
    """JSON of ``value``, indented by two spaces a level; a list of scalars, and an
    object that fits in ``width`` columns, on one line (a rule per line)."""
    pad = "  " * level
    one = json.dumps(value, separators=(", ", ": "))
    scalar = not isinstance(value, dict | list)
    if scalar or (isinstance(value, list) and not any(isinstance(v, dict | list) for v in value)):
        return one
    if len(pad) + len(one) <= width and level > 0:
        return one
    inner = "  " * (level + 1)
    if isinstance(value, dict):
        items = [f"{inner}{json.dumps(k)}: {_dump(v, level + 1, width)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}" if items else "{}"
    items = [f"{inner}{_dump(v, level + 1, width)}" for v in value]
    return "[\n" + ",\n".join(items) + f"\n{pad}]" if items else "[]"


def render_json5(config: Mapping[str, Any], header: Sequence[str] = ()) -> str:
    """``config`` as a JSON5 file (plain JSON is JSON5): ``//`` comment lines, then the
    JSON, indented, with each short object (a rule, a subject) on one line."""
    lines = [f"// {line}".rstrip() for line in header]
    return "\n".join([*lines, _dump(dict(config))]) + "\n"


def grants_table(robot: str, pool: str = "default") -> str:
    """A Markdown table of every role's grants (for docs and ``m3p2i acl --table``)."""
    grants = role_grants(robot, pool)
    head = ("role", "publishes", "subscribes", "answers", "queries", "liveliness")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for role in ROLES:
        g = grants[role]
        live = [f"token `{k}`" for k in g.tokens] + [f"watch `{k}`" for k in g.watches]
        live += [f"list `{k}`" for k in g.lists]
        cells = [
            ", ".join(f"`{k}`" for k in keys) or "-"
            for keys in (g.publishes, g.subscribes, g.answers, g.queries)
        ]
        out.append(f"| {role} | " + " | ".join([*cells, ", ".join(live) or "-"]) + " |")
    return "\n".join(out) + "\n"
