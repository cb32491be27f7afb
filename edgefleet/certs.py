"""`edgefleet certs`: the fleet's credentials and its router's access rules (docs/deployment.md).

Creates a certificate authority and, signed by it, a key and certificate per robot (CN = robot id), for the
edge (CN `edge-1`), the router (CN `router`, names `router`, `localhost`, `127.0.0.1`) and a client role
(CN `client`); random passwords for the user/password variant; and the router configs whose access control
(default deny) confines each identity to its keys. Written outside the repository by default, keys 0600.
An existing CA is kept (and reused to sign) unless `--force`: re-running never invalidates a deployment.

The access-control table lives here, in `acl_config`, and deploy/zenoh/router-*.json5 are its output for
fleet `demo`, robots r1-r4 (tests/e2e/test_compose.py checks that they do not drift apart). The keys and
certificates themselves are edgefleet.certs_x509's, the one module that needs `cryptography`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from shared.flags import add_fleet_flag
from shared.keys import validate_edge_id, validate_fleet, validate_robot_id

log = logging.getLogger(__name__)

DEFAULT_OUT = Path(os.environ.get("XDG_DATA_HOME", Path.home() / ".local" / "share")) / "edgefleet" / "certs"
DEFAULT_ROBOTS = ("r1", "r2", "r3", "r4")
EDGE_CN = "edge-1"
ROUTER_CN = "router"
CLIENT_CN = "client"
ROUTER_DNS_NAMES = ("router", "localhost")  # `router`: the compose service name
ROUTER_IP_NAMES = ("127.0.0.1",)
CERTS_MOUNT = "/certs"  # where the compose file mounts this directory (and the committed configs expect it)
ROUTER_PORT = 7447
VALIDITY_DAYS = 825

Role = Literal["robot", "edge", "client"]
Auth = Literal["mtls", "usrpwd"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument(
        "--robots",
        default=",".join(DEFAULT_ROBOTS),
        help="comma-separated robot ids, one certificate each (default r1,r2,r3,r4)",
    )
    add_fleet_flag(p, help="fleet name the access rules are written for")
    p.add_argument("--edge-id", default=EDGE_CN, help=f"the edge's certificate CN (default {EDGE_CN})")
    p.add_argument("--days", type=int, default=VALIDITY_DAYS, help="validity of the new certificates")
    p.add_argument("--force", action="store_true", help="replace an existing CA (invalidates old certs)")


@dataclass(frozen=True)
class Identity:
    """One subject of the access rules: its name (certificate CN and user name) and its role."""

    name: str
    role: Role


def identities(robot_ids: Sequence[str], *, edge_id: str = EDGE_CN) -> list[Identity]:
    """Every client identity of a fleet: its robots, the edge and the client role."""
    robots = [Identity(validate_robot_id(r), "robot") for r in robot_ids]
    return [*robots, Identity(validate_edge_id(edge_id), "edge"), Identity(CLIENT_CN, "client")]


# --- access control ---------------------------------------------------------------------------------------
# Flows are seen from the router: `ingress` is what a subject sends in, `egress` what the router hands it.
# A subscriber needs its declaration in and the samples out; a querier its query in and the replies out.
# Routers also forward declarations to clients (so a publisher knows a subscriber exists): allowed on the
# keys a subject may use at all. Rules on concrete keys do not admit wildcard subscriptions, so the edge's
# `robot/*/pose` needs its own wildcard key.

_PUB_MSGS = ["put", "delete"]
_DECL_MSGS = ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber", "liveliness_token"]


def _rule(rule_id: str, messages: list[str], flows: list[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": sorted(set(keys)),
    }


def _wild(keys: Iterable[str]) -> list[str]:
    """`keys` with the robot id replaced by `*`: ``.../robot/r1/pose`` -> ``.../robot/*/pose``."""
    out = []
    for key in keys:
        parts = key.split("/")
        if len(parts) == 5 and parts[2] == "robot":
            parts[3] = "*"
        out.append("/".join(parts))
    return out


def _role_rules(ident: Identity, fleet: str) -> list[dict[str, Any]]:
    """The allow rules of one identity (rule ids are prefixed with its name)."""
    pre = f"edgefleet/{fleet}"
    if ident.role == "robot":
        return _robot_rules(ident.name, pre)
    if ident.role == "edge":
        return _edge_rules(ident.name, pre)
    return _client_rules(ident.name, pre)


def _robot_rules(n: str, pre: str) -> list[dict[str, Any]]:
    robot = f"{pre}/robot/{n}"
    own_adv, all_adv = f"{robot}/sightings/@adv/**", f"{pre}/robot/*/sightings/@adv/**"
    writes = [f"{robot}/pose", f"{robot}/sightings", f"{robot}/status", f"{robot}/scan"]
    reads = [f"{robot}/route", f"{robot}/cmd", f"{pre}/edge/map", f"{pre}/edge/fleet"]
    token = [f"{pre}/alive/robot/{n}"]
    queries = [f"{pre}/edge/clock"]
    return [
        _rule(f"{n}-publish", _PUB_MSGS, ["ingress"], writes),
        _rule(f"{n}-subscribe", ["declare_subscriber"], ["ingress"], reads),
        _rule(f"{n}-deliver", ["put"], ["egress"], reads),
        _rule(f"{n}-liveliness", ["liveliness_token"], ["ingress"], token),
        _rule(f"{n}-query", ["query"], ["ingress"], queries),
        _rule(f"{n}-replies", ["reply"], ["egress"], queries),
        # the edge's and the client's wildcard subscriptions: a publisher hears of them, else it
        # filters its own samples out (writer-side filtering)
        _rule(f"{n}-declarations", _DECL_MSGS, ["egress"], [*writes, *_wild(writes), *queries]),
        # zenoh-ext history and recovery (AdvancedPublisher): its cache's queryable, its liveliness
        # token and its heartbeats under its own `sightings/@adv/**`; the cache replies on the key
        _rule(f"{n}-history", ["declare_queryable", "liveliness_token", "put"], ["ingress"], [own_adv]),
        _rule(f"{n}-history-replies", ["reply"], ["ingress"], [f"{robot}/sightings"]),
        # the edge's history and recovery queries and its heartbeat subscription name every robot
        # (`robot/*/sightings/@adv/...`); without the latter the heartbeats are filtered out
        _rule(f"{n}-history-queries", ["query", "declare_subscriber"], ["egress"], [all_adv]),
    ]


def _edge_rules(n: str, pre: str) -> list[dict[str, Any]]:
    robot_keys = [f"{pre}/robot/*/{t}" for t in ("pose", "sightings", "status", "goal", "scan")]
    writes = [f"{pre}/robot/*/route", f"{pre}/robot/*/cmd", f"{pre}/edge/map", f"{pre}/edge/fleet"]
    served = [f"{pre}/edge/metrics", f"{pre}/edge/clock"]
    adv = f"{pre}/robot/*/sightings/@adv/**"
    return [
        _rule(f"{n}-subscribe", ["declare_subscriber"], ["ingress"], robot_keys),
        _rule(f"{n}-deliver", ["put"], ["egress"], robot_keys),
        _rule(f"{n}-publish", _PUB_MSGS, ["ingress"], writes),
        _rule(f"{n}-serve", ["declare_queryable"], ["ingress"], served),
        _rule(f"{n}-queries", ["query"], ["egress"], served),
        _rule(f"{n}-replies", ["reply"], ["ingress"], served),
        _rule(f"{n}-liveliness", ["liveliness_token"], ["ingress"], [f"{pre}/alive/edge/{n}"]),
        _rule(f"{n}-presence", ["declare_liveliness_subscriber"], ["ingress"], [f"{pre}/alive/robot/*"]),
        _rule(f"{n}-presence-tokens", ["liveliness_token"], ["egress"], [f"{pre}/alive/robot/*"]),
        _rule(f"{n}-declarations", _DECL_MSGS, ["egress"], [*writes, *robot_keys]),
        # zenoh-ext history and recovery (AdvancedSubscriber): its queries, heartbeat and liveliness
        # subscriptions under `robot/*/sightings/@adv/**`; the caches reply on the sightings keys
        _rule(
            f"{n}-history",
            ["query", "declare_subscriber", "declare_liveliness_subscriber"],
            ["ingress"],
            [adv],
        ),
        _rule(f"{n}-history-deliver", ["put", "liveliness_token"], ["egress"], [adv]),
        _rule(f"{n}-history-replies", ["reply"], ["egress"], [f"{pre}/robot/*/sightings"]),
    ]


def _client_rules(n: str, pre: str) -> list[dict[str, Any]]:
    reads = [f"{pre}/robot/*/pose", f"{pre}/robot/*/status", f"{pre}/edge/map"]
    goals = [f"{pre}/robot/*/goal"]
    queries = [f"{pre}/edge/metrics"]
    return [
        _rule(f"{n}-goals", _PUB_MSGS, ["ingress"], goals),
        _rule(f"{n}-subscribe", ["declare_subscriber"], ["ingress"], reads),
        _rule(f"{n}-deliver", ["put"], ["egress"], reads),
        _rule(f"{n}-query", ["query"], ["ingress"], queries),
        _rule(f"{n}-replies", ["reply"], ["egress"], queries),
        _rule(f"{n}-declarations", _DECL_MSGS, ["egress"], [*goals, *queries]),
    ]


def acl_config(
    fleet: str, robot_ids: Sequence[str], *, auth: Auth = "mtls", edge_id: str = EDGE_CN
) -> dict[str, Any]:
    """The router's `access_control` section: default deny, one subject and policy per identity, subjects
    matched by certificate CN (`mtls`) or user name (`usrpwd`)."""
    validate_fleet(fleet)
    field = "cert_common_names" if auth == "mtls" else "usernames"
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in identities(robot_ids, edge_id=edge_id):
        own = _role_rules(ident, fleet)
        rules += own
        subjects.append({"id": ident.name, field: [ident.name]})
        policies.append({"id": ident.name, "subjects": [ident.name], "rules": [r["id"] for r in own]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    fleet: str,
    robot_ids: Sequence[str],
    *,
    auth: Auth = "mtls",
    certs_dir: str = CERTS_MOUNT,
    edge_id: str = EDGE_CN,
) -> dict[str, Any]:
    """A complete router config: listener, multicast off, timestamping, authentication and access control.

    Paths point into `certs_dir` (the compose file's mount); `edgefleet router --tls-dir` overrides them."""
    conf: dict[str, Any] = {"mode": "router"}
    if auth == "mtls":
        conf["listen"] = {"endpoints": [f"tls/0.0.0.0:{ROUTER_PORT}"]}
        conf["transport"] = {
            "link": {
                "protocols": ["tls"],  # nothing but mutual TLS is accepted
                "tls": {
                    "root_ca_certificate": f"{certs_dir}/ca.pem",
                    "listen_certificate": f"{certs_dir}/{ROUTER_CN}.pem",
                    "listen_private_key": f"{certs_dir}/{ROUTER_CN}.key",
                    "enable_mtls": True,
                },
            }
        }
    else:
        conf["listen"] = {"endpoints": [f"tcp/0.0.0.0:{ROUTER_PORT}"]}
        conf["transport"] = {
            "auth": {"usrpwd": {"dictionary_file": f"{certs_dir}/usrpwd/dictionary.txt"}},
        }
    conf["scouting"] = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    conf["timestamping"] = {"enabled": {"router": True, "peer": True, "client": False}}
    conf["access_control"] = acl_config(fleet, robot_ids, auth=auth, edge_id=edge_id)
    return conf


def router_config_text(fleet: str, robot_ids: Sequence[str], *, auth: Auth = "mtls") -> str:
    """`router_config` as the JSON5 file deploy/zenoh/ holds (JSON is JSON5), with a header comment."""
    what = "mutual TLS" if auth == "mtls" else "user/password (tcp: authenticated, not encrypted)"
    header = (
        f"// The edgefleet router with {what} and access control, default deny: fleet {fleet!r},\n"
        f"// robots {', '.join(robot_ids)}. Generated by `edgefleet certs` (edgefleet/certs.py: the ACL\n"
        f"// table lives there); regenerate rather than edit. Paths are the compose mount {CERTS_MOUNT};\n"
        "// `edgefleet router --tls-dir/--password-file` replaces them for a local run.\n"
    )
    return header + json.dumps(router_config(fleet, robot_ids, auth=auth), indent=2) + "\n"


# --- keys and certificates --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pki:
    """What `create_pki` wrote: the directory and the names of the identities with a key and certificate."""

    out: Path
    names: tuple[str, ...]

    def cert(self, name: str) -> Path:
        return self.out / f"{name}.pem"

    def key(self, name: str) -> Path:
        return self.out / f"{name}.key"

    @property
    def ca(self) -> Path:
        return self.out / "ca.pem"

    def password_file(self, name: str) -> Path:
        return self.out / "usrpwd" / f"{name}.password"

    @property
    def dictionary(self) -> Path:
        return self.out / "usrpwd" / "dictionary.txt"


def create_pki(
    out: Path,
    robot_ids: Sequence[str],
    *,
    fleet: str = "demo",
    edge_id: str = EDGE_CN,
    days: int = VALIDITY_DAYS,
    force: bool = False,
) -> Pki:
    """Create (or reuse) the CA in `out` and issue every identity's key and certificate, the passwords and
    the router configs (`out/zenoh/`). Raises FileExistsError for a CA key without its certificate."""
    # `cryptography` only there: the rest of edgefleet does not need it
    from edgefleet import certs_x509

    idents = identities(robot_ids, edge_id=edge_id)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=5)  # tolerate clock skew
    until = now + datetime.timedelta(days=days)
    ca, created = certs_x509.load_or_create_ca(out, now=now, days=days, force=force)
    if created:
        log.info("created a new CA in %s", out)
    else:
        log.info("reusing the CA in %s (--force replaces it)", out)
    leaves = [(ROUTER_CN, "server"), *((i.name, "client") for i in idents)]
    for cn, kind in leaves:
        server = kind == "server"
        dns_names, ip_names = (ROUTER_DNS_NAMES, ROUTER_IP_NAMES) if server else ((cn,), ())
        certs_x509.issue(
            out, ca, cn, server=server, dns_names=dns_names, ip_names=ip_names, now=now, until=until
        )
    pki = Pki(out, tuple(cn for cn, _ in leaves))
    _write_passwords(pki, idents, force=force)
    configs = out / "zenoh"
    configs.mkdir(exist_ok=True)
    for auth in ("mtls", "usrpwd"):
        (configs / f"router-{auth}.json5").write_text(router_config_text(fleet, robot_ids, auth=auth))
    return pki


def _write_passwords(pki: Pki, idents: Sequence[Identity], *, force: bool) -> None:
    """The user/password variant: a random password per identity (an existing one kept unless `force`),
    and the dictionary the router reads."""
    from edgefleet.certs_x509 import write_private

    lines = []
    for ident in idents:
        pw_file = pki.password_file(ident.name)
        if pw_file.exists() and not force:
            password = pw_file.read_text().strip()
        else:
            password = secrets.token_urlsafe(24)
            write_private(pw_file, (password + "\n").encode())
        lines.append(f"{ident.name}:{password}\n")
    write_private(pki.dictionary, "".join(lines).encode())


def run(args: argparse.Namespace) -> int:
    robot_ids = [r.strip() for r in args.robots.split(",") if r.strip()]
    if not robot_ids:
        log.error("--robots needs at least one robot id")
        return 2
    try:
        pki = create_pki(
            args.out, robot_ids, fleet=args.fleet, edge_id=args.edge_id, days=args.days, force=args.force
        )
    except (ValueError, OSError) as err:
        log.error("%s", err)
        return 1
    print(f"certificates for {', '.join(pki.names)} in {pki.out}")
    print(f"router configs for fleet {args.fleet!r} in {pki.out / 'zenoh'}")
    return 0


__all__ = [
    "CERTS_MOUNT",
    "CLIENT_CN",
    "DEFAULT_OUT",
    "EDGE_CN",
    "ROUTER_CN",
    "Identity",
    "Pki",
    "acl_config",
    "add_arguments",
    "create_pki",
    "identities",
    "router_config",
    "router_config_text",
    "run",
]
