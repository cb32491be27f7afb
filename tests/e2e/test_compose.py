"""docker-compose.yml and deploy/ checked without a Docker engine (none on the development machines): every
file it mounts exists, every service command is a valid `edgefleet` command line, and every endpoint,
identity and certificate path matches the Zenoh configs and the names `edgefleet certs` produces. The same
configs and identities run for real in tests/test_secure.py and tests/test_e2e_secure_demo.py."""

from __future__ import annotations

import json
import shlex
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
import yaml
import zenoh

from edgefleet.certs import CERTS_MOUNT, ROUTER_CN, ROUTER_DNS_NAMES, identities, router_config_text
from edgefleet.cli import COMMANDS, build_parser
from tests.support.paths import ROOT

COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES: dict[str, dict[str, Any]] = COMPOSE["services"]
EDGEFLEET = {name: s for name, s in SERVICES.items() if s.get("image", "").startswith("edgefleet")}
PROGRAMS = {name: s for name, s in EDGEFLEET.items() if name != "certs"}
ROUTER = SERVICES["router"]
PARSER = build_parser()


def command(service: dict[str, Any]) -> list[str]:
    cmd = service["command"]
    return shlex.split(cmd) if isinstance(cmd, str) else [str(c) for c in cmd]


def mounts(service: dict[str, Any]) -> dict[str, str]:
    """target -> source of each volume entry (short syntax)."""
    out = {}
    for entry in service.get("volumes", []):
        source, target, *_ = entry.split(":")
        out[target] = source
    return out


def host_path(service: dict[str, Any], container_path: str) -> Path | str:
    """The repository file behind `container_path` in `service`, or the named volume's name."""
    p = PurePosixPath(container_path)
    for target, source in mounts(service).items():
        if p == PurePosixPath(target) or PurePosixPath(target) in p.parents:
            if not source.startswith("."):
                return source  # a named volume
            return ROOT / source / p.relative_to(target)
    raise AssertionError(f"{container_path} is not under any mount of the service")


def zenoh_config(service: dict[str, Any], container_path: str) -> dict[str, Any]:
    path = host_path(service, container_path)
    assert isinstance(path, Path) and path.is_file(), path
    conf = zenoh.Config.from_file(str(path))  # zenoh's own parser: a valid config
    return {
        k: json.loads(conf.get_json(k))
        for k in ("mode", "listen/endpoints", "connect/endpoints", "scouting", "transport", "access_control")
    }


CERTS_ARGS = PARSER.parse_args(command(SERVICES["certs"]))
ROBOT_IDS = [r for r in CERTS_ARGS.robots.split(",") if r]
IDENTITIES = {i.name: i.role for i in identities(ROBOT_IDS, edge_id=CERTS_ARGS.edge_id)}
ROUTER_FILE = command(ROUTER)[command(ROUTER).index("-c") + 1]
ROUTER_CONF = zenoh_config(ROUTER, ROUTER_FILE)


def test_every_mounted_file_exists_and_every_volume_is_declared() -> None:
    for name, service in SERVICES.items():
        for source in mounts(service).values():
            if source.startswith("."):
                assert (ROOT / source).exists(), (name, source)
            else:
                assert source in COMPOSE["volumes"], (name, source)
    # the certs volume is exactly what `edgefleet certs` writes, mounted where every program expects it
    assert mounts(SERVICES["certs"]) == {CERTS_MOUNT: "certs"}
    assert CERTS_ARGS.command == "certs" and str(CERTS_ARGS.out) == CERTS_MOUNT
    for name, service in [*PROGRAMS.items(), ("router", ROUTER)]:
        assert mounts(service)[CERTS_MOUNT] == "certs", name
        assert any(e.endswith(":ro") for e in service["volumes"]), name


@pytest.mark.parametrize("name", sorted(EDGEFLEET))
def test_every_service_command_is_a_valid_edgefleet_command_line(name: str) -> None:
    argv = command(EDGEFLEET[name])
    assert argv[0] in COMMANDS
    args = PARSER.parse_args(argv)  # exits (fails the test) on an unknown flag or a bad value
    if name == "certs":
        return
    assert args.fleet == CERTS_ARGS.fleet
    assert Path(args.scenario).is_absolute() and (ROOT / Path(args.scenario).relative_to("/app")).is_file()


@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_every_program_joins_the_router_endpoint_with_its_own_identity(name: str) -> None:
    args = PARSER.parse_args(command(PROGRAMS[name]))
    (listen,) = ROUTER_CONF["listen/endpoints"]
    scheme, address = listen.split("/", 1)
    port = address.rsplit(":", 1)[1]
    assert args.connect == [f"{scheme}/router:{port}"]
    assert "router" in SERVICES and "router" in ROUTER_DNS_NAMES  # the name the router's cert carries
    assert args.identity in IDENTITIES
    assert str(args.tls_dir) == CERTS_MOUNT
    if args.command == "robot":
        assert args.ids == [args.identity] and IDENTITIES[args.identity] == "robot"
        assert args.others_from == "edge"  # robots may not read each other's poses
    if args.command == "edge":
        assert args.identity == args.edge_id and IDENTITIES[args.identity] == "edge"
    client = zenoh_config(PROGRAMS[name], str(args.config))
    assert client["mode"] == "client"
    assert client["connect/endpoints"] == args.connect
    tls = client["transport"]["link"]["tls"]
    assert tls["root_ca_certificate"] == f"{CERTS_MOUNT}/ca.pem" and tls["enable_mtls"] is True


def test_every_robot_service_has_a_certificate_and_access_rules() -> None:
    robots = {PARSER.parse_args(command(s)).identity for s in PROGRAMS.values() if s["command"][0] == "robot"}
    assert robots == set(ROBOT_IDS)
    acl = ROUTER_CONF["access_control"]
    subjects = {cn for s in acl["subjects"] for cn in s["cert_common_names"]}
    assert subjects == set(IDENTITIES)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_the_router_config_is_mutual_tls_only_with_the_certs_paths() -> None:
    assert ROUTER["image"].startswith("eclipse/zenoh")
    assert ROUTER_CONF["mode"] == "router"
    assert all(e.startswith("tls/") for e in ROUTER_CONF["listen/endpoints"])
    link = ROUTER_CONF["transport"]["link"]
    assert link["protocols"] == ["tls"]
    tls = link["tls"]
    assert tls["enable_mtls"] is True
    assert tls["root_ca_certificate"] == f"{CERTS_MOUNT}/ca.pem"
    assert tls["listen_certificate"] == f"{CERTS_MOUNT}/{ROUTER_CN}.pem"
    assert tls["listen_private_key"] == f"{CERTS_MOUNT}/{ROUTER_CN}.key"
    assert host_path(ROUTER, tls["listen_certificate"]) == "certs"


def test_multicast_is_off_everywhere() -> None:
    for path in sorted((ROOT / "deploy" / "zenoh").glob("*.json5")):
        conf = zenoh.Config.from_file(str(path))
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, path


@pytest.mark.parametrize("auth", ["mtls", "usrpwd"])
def test_committed_router_configs_are_what_edgefleet_certs_generates(auth: str) -> None:
    committed = (ROOT / "deploy" / "zenoh" / f"router-{auth}.json5").read_text()
    assert committed == router_config_text(CERTS_ARGS.fleet, ROBOT_IDS, auth=auth)  # type: ignore[arg-type]


def test_long_running_services_restart_and_report_health() -> None:
    for name, service in SERVICES.items():
        if name == "certs":
            assert service["restart"] == "no"
            continue
        assert service["restart"] == "unless-stopped", name
        assert service["healthcheck"]["test"], name
    assert SERVICES["edge-viewer"]["profiles"] == ["viewer"]


def test_the_dockerfile_is_slim_non_root_cpu_torch_and_secret_free() -> None:
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    assert any(line.startswith("USER ") and "root" not in line for line in lines)
    assert "--index-url https://download.pytorch.org/whl/cpu" in text
    copied = [line.split()[1] for line in lines if line.startswith("COPY ")]
    assert not any("cert" in c or c.endswith((".pem", ".key")) for c in copied)
    for source in copied:
        assert (ROOT / source).exists(), source
