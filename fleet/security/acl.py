"""The router's access control, generated from the robot registry.

Everything is denied unless a rule allows it. Rules are per direction as the router sees them:
`ingress` is what a remote sends into the router, `egress` what the router forwards to it.

- robot rX (certificate CN "rX"): may put under `robots/rX/**` (heartbeats), ask `robots/rX/episodes`
  (deliveries) and `models/**` (weights), subscribe to `robots/rX/commands`; receives only the
  replies to its own queries and its own commands. It never sees another robot's keys.
- viewers (CN "viewer-<name>"): subscribe to anything of the fleet, ask for models and the
  coordinator's status; send nothing (no puts, no deliveries).
- the coordinator (CN "coordinator"), when it joins a router instead of embedding one: everything
  under the fleet's prefix. (An embedded router's own session is not filtered.)
- a home router (CN "router-<home>"): what the robots registered in that home may do, and no
  more, since their traffic reaches the central router through its link. It cannot act for
  another home's robots, send commands, serve deliveries or models, or read the fleet's status,
  so a compromised home router compromises its own home's robots, not the fleet.

Zenoh applies a rule to a declaration when the declared key expression lies inside the rule's,
and a put from a declared publisher reaches a subscriber only if the publisher's side may receive
that subscriber's declaration: hence the egress `declare_subscriber` rules. Liveliness tokens are
filtered like the rest: with zenoh 1.x, a robot's token under another robot's key does not reach
the coordinator (tests/security/test_tls.py keeps this true). Presence still never counts for
more than presence: an episode counts only through the authenticated ingest path.

The config is static: Zenoh reads it when the router opens, so a robot added to the registry can
connect after the coordinator restarts.
"""

from __future__ import annotations

from typing import Any

from fleet.protocol.keys import Keys

VIEWER_PREFIX = "viewer-"
ROUTER_PREFIX = "router-"
COORDINATOR_CN = "coordinator"


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": key_exprs,
    }


def robot_rules(keys: Keys, robot_id: str, prefix: str = "") -> list[dict[str, Any]]:
    """What robot `robot_id` may do (rule ids start with `prefix`, so a router can hold copies)."""
    own = f"{keys.prefix}/robots/{robot_id}"
    models = f"{keys.prefix}/models/**"
    robot_id_ = prefix + robot_id
    return [
        _rule(
            f"{robot_id_}-in", ["ingress"], ["put", "liveliness_token"], [f"{own}/heartbeat", f"{own}/alive"]
        ),
        _rule(f"{robot_id_}-ask", ["ingress"], ["query"], [keys.episodes(robot_id), models]),
        _rule(f"{robot_id_}-listen", ["ingress"], ["declare_subscriber"], [keys.commands(robot_id)]),
        _rule(f"{robot_id_}-out", ["egress"], ["put"], [keys.commands(robot_id)]),
        _rule(f"{robot_id_}-answers", ["egress"], ["reply"], [keys.episodes(robot_id), models]),
        _rule(
            f"{robot_id_}-routes",
            ["egress"],
            ["declare_subscriber", "declare_queryable"],
            [f"{own}/**", models],
        ),
    ]


def access_control(
    keys: Keys, robot_ids: list[str], viewers: list[str], routers: dict[str, list[str]] | None = None
) -> dict[str, Any]:
    """Zenoh's `access_control` section for these robots, viewers and home routers (each home
    router's name is the home it serves, mapped to the robots registered there); default: deny."""
    everything = f"{keys.prefix}/**"
    readable_by_viewers = f"{keys.prefix}/models/**"
    rules = [
        _rule(
            "coordinator-all",
            ["ingress", "egress"],
            [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "declare_queryable",
                "reply",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            [everything],
        ),
        _rule(
            "viewer-in",
            ["ingress"],
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            [everything],
        ),
        _rule("viewer-ask", ["ingress"], ["query"], [readable_by_viewers, keys.coordinator_status]),
        _rule("viewer-out", ["egress"], ["put", "liveliness_token", "declare_queryable"], [everything]),
        _rule("viewer-answers", ["egress"], ["reply"], [readable_by_viewers, keys.coordinator_status]),
    ]
    subjects = [{"id": "coordinator", "cert_common_names": [COORDINATOR_CN]}]
    policies = [{"id": "coordinator", "rules": ["coordinator-all"], "subjects": ["coordinator"]}]
    if viewers:
        subjects.append({"id": "viewers", "cert_common_names": [VIEWER_PREFIX + v for v in viewers]})
        policies.append(
            {
                "id": "viewers",
                "rules": ["viewer-in", "viewer-ask", "viewer-out", "viewer-answers"],
                "subjects": ["viewers"],
            }
        )
    for robot_id in robot_ids:
        mine = robot_rules(keys, robot_id)
        rules.extend(mine)
        subjects.append({"id": f"robot-{robot_id}", "cert_common_names": [robot_id]})
        policies.append(
            {"id": f"robot-{robot_id}", "rules": [r["id"] for r in mine], "subjects": [f"robot-{robot_id}"]}
        )
    for home, robots in sorted((routers or {}).items()):
        theirs = [
            rule
            for robot_id in robots
            for rule in robot_rules(keys, robot_id, prefix=f"{ROUTER_PREFIX}{home}-")
        ]
        if not theirs:
            continue  # a router of a home without robots may connect to nothing
        # A router routes by declarations: it must learn of the coordinator's queryables and
        # subscribers, declared over every robot's keys (robots/*/episodes), to forward its
        # robots' traffic to them. Declarations only: data still flows for its robots' keys alone.
        theirs.append(
            _rule(
                f"{ROUTER_PREFIX}{home}-routes",
                ["egress"],
                ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"],
                [f"{keys.prefix}/robots/**", f"{keys.prefix}/models/**"],
            )
        )
        rules.extend(theirs)
        subjects.append({"id": f"{ROUTER_PREFIX}{home}", "cert_common_names": [ROUTER_PREFIX + home]})
        policies.append(
            {
                "id": f"{ROUTER_PREFIX}{home}",
                "rules": [r["id"] for r in theirs],
                "subjects": [f"{ROUTER_PREFIX}{home}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
