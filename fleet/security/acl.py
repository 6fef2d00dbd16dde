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

Zenoh applies a rule to a declaration when the declared key expression lies inside the rule's,
and a put from a declared publisher reaches a subscriber only if the publisher's side may receive
that subscriber's declaration: hence the egress `declare_subscriber` rules. Liveliness tokens pass
deny-all rules (upstream issue 1562), so presence alone is never trusted: an episode counts only
through the authenticated ingest path.

The config is static: Zenoh reads it when the router opens, so a robot added to the registry can
connect after the coordinator restarts.
"""

from __future__ import annotations

from typing import Any

from fleet.protocol.keys import Keys

VIEWER_PREFIX = "viewer-"
COORDINATOR_CN = "coordinator"


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": key_exprs}


def robot_rules(keys: Keys, robot_id: str) -> list[dict[str, Any]]:
    own = f"{keys.prefix}/robots/{robot_id}"
    models = f"{keys.prefix}/models/**"
    return [
        _rule(f"{robot_id}-in", ["ingress"], ["put", "liveliness_token"], [f"{own}/heartbeat", f"{own}/alive"]),
        _rule(f"{robot_id}-ask", ["ingress"], ["query"], [keys.episodes(robot_id), models]),
        _rule(f"{robot_id}-listen", ["ingress"], ["declare_subscriber"], [keys.commands(robot_id)]),
        _rule(f"{robot_id}-out", ["egress"], ["put"], [keys.commands(robot_id)]),
        _rule(f"{robot_id}-answers", ["egress"], ["reply"], [keys.episodes(robot_id), models]),
        _rule(f"{robot_id}-routes", ["egress"], ["declare_subscriber", "declare_queryable"], [f"{own}/**", models]),
    ]


def access_control(keys: Keys, robot_ids: list[str], viewers: list[str]) -> dict[str, Any]:
    """Zenoh's `access_control` section for these robots and viewers (default: deny)."""
    everything = f"{keys.prefix}/**"
    readable_by_viewers = f"{keys.prefix}/models/**"
    rules = [
        _rule("coordinator-all", ["ingress", "egress"], ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"], [everything]),
        _rule("viewer-in", ["ingress"], ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"], [everything]),
        _rule("viewer-ask", ["ingress"], ["query"], [readable_by_viewers, keys.coordinator_status]),
        _rule("viewer-out", ["egress"], ["put", "liveliness_token", "declare_queryable"], [everything]),
        _rule("viewer-answers", ["egress"], ["reply"], [readable_by_viewers, keys.coordinator_status]),
    ]
    subjects = [{"id": "coordinator", "cert_common_names": [COORDINATOR_CN]}]
    policies = [{"id": "coordinator", "rules": ["coordinator-all"], "subjects": ["coordinator"]}]
    if viewers:
        subjects.append({"id": "viewers", "cert_common_names": [VIEWER_PREFIX + v for v in viewers]})
        policies.append({"id": "viewers", "rules": ["viewer-in", "viewer-ask", "viewer-out", "viewer-answers"], "subjects": ["viewers"]})
    for robot_id in robot_ids:
        mine = robot_rules(keys, robot_id)
        rules.extend(mine)
        subjects.append({"id": f"robot-{robot_id}", "cert_common_names": [robot_id]})
        policies.append({"id": f"robot-{robot_id}", "rules": [r["id"] for r in mine], "subjects": [f"robot-{robot_id}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
