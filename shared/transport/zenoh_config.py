"""How a program joins the Zenoh network: `ConnectionConfig`, and the TLS and password settings of a
secured router (`security_json5`), both as the Zenoh JSON5 config they stand for.

The flags that fill a `ConnectionConfig` are in `shared.transport.flags`; the session it opens is in
`shared.transport.zenoh_session`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class ConnectionConfig:
    """How a program joins the Zenoh network.

    `config_file` is a Zenoh JSON5 config; the other fields override it when set. Multicast scouting is
    off unless asked for (docker networks do not carry it, and tests must not find strangers).
    `lease_s` sets `transport.link.tx.lease`: how soon peers notice this process frozen. `net_priority`
    (1-99; 0 leaves them as they are) runs this process's Zenoh network threads under SCHED_FIFO at that
    priority once the session is open (`shared.host.prioritize_network_threads`).
    """

    mode: Mode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    multicast_scouting: bool = False
    lease_s: float | None = None
    extra_json5: tuple[tuple[str, str], ...] = ()  # (key, json5 value) pairs inserted last
    net_priority: int = 0

    def to_zenoh(self) -> zenoh.Config:
        """The Zenoh config this describes (raises ValueError naming the file or key that is wrong)."""
        if self.config_file is not None:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except Exception as err:  # zenoh raises its own ZError with the parser's message
                raise ValueError(f"{self.config_file}: not a valid Zenoh config: {err}") from err
        else:
            conf = zenoh.Config()
        inserts: list[tuple[str, str]] = [("mode", json.dumps(self.mode))]
        if self.connect:
            inserts.append(("connect/endpoints", json.dumps(list(self.connect))))
        if self.listen:
            inserts.append(("listen/endpoints", json.dumps(list(self.listen))))
        inserts.append(("scouting/multicast/enabled", json.dumps(self.multicast_scouting)))
        if self.lease_s is not None:
            inserts.append(("transport/link/tx/lease", json.dumps(int(self.lease_s * 1000))))
        inserts.extend(self.extra_json5)
        for key, value in inserts:
            try:
                conf.insert_json5(key, value)
            except Exception as err:
                raise ValueError(f"Zenoh config key {key!r} = {value}: {err}") from err
        return conf


def security_json5(
    *, mode: Mode, identity: str | None, tls_dir: Path | None, password_file: Path | None
) -> tuple[tuple[str, str], ...]:
    """Config inserts for `--identity`, `--tls-dir` and `--password-file` (ValueError if incomplete).

    `tls_dir` is laid out as `edgefleet certs` writes it: DIR/ca.pem and DIR/<identity>.pem/.key. A router
    presents its certificate on its listeners and demands one from every client (mutual TLS); a client or
    peer presents its own (Zenoh sends none unless `enable_mtls` is set on its side too). A router's
    `password_file` is the user:password dictionary; anyone else's holds its own password (kept out of
    the command line, where `ps` would show it).
    """
    inserts: list[tuple[str, str]] = []
    if (tls_dir is not None or (password_file is not None and mode != "router")) and not identity:
        raise ValueError("--tls-dir and --password-file need --identity NAME")
    if tls_dir is not None and identity:
        side = "listen" if mode == "router" else "connect"
        tls = "transport/link/tls"
        inserts += [
            (f"{tls}/root_ca_certificate", json.dumps(str(tls_dir / "ca.pem"))),
            (f"{tls}/{side}_certificate", json.dumps(str(tls_dir / f"{identity}.pem"))),
            (f"{tls}/{side}_private_key", json.dumps(str(tls_dir / f"{identity}.key"))),
            (f"{tls}/enable_mtls", "true"),
        ]
    if password_file is not None:
        usrpwd = "transport/auth/usrpwd"
        if mode == "router":
            inserts.append((f"{usrpwd}/dictionary_file", json.dumps(str(password_file))))
        else:
            try:
                password = password_file.read_text().strip()
            except OSError as err:
                raise ValueError(f"--password-file {password_file}: {err}") from err
            inserts += [
                (f"{usrpwd}/user", json.dumps(identity)),
                (f"{usrpwd}/password", json.dumps(password)),
            ]
    return tuple(inserts)


__all__ = ["DEFAULT_ROUTER_ENDPOINT", "MODES", "ConnectionConfig", "Mode", "security_json5"]
