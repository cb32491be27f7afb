"""The transport: every use of Zenoh by edgefleet's programs is in this package (only `bench callbacks`,
which times raw Zenoh callbacks, opens sessions of its own).

- `seam`: the `Transport` protocol and its value types (`Received`, `PresenceEvent`, `Inbox`, ...),
  which `shared.membus` implements in memory; nothing there imports Zenoh.
- `zenoh_session`: `ZenohTransport`, the seam over one Zenoh session, and `open_transport`.
- `zenoh_config`: `ConnectionConfig`, how a program joins the network, and the TLS and password settings
  of a secured router, as Zenoh JSON5.
- `flags`: the connection flags every program takes, and the `ConnectionConfig` they give.

The names below are the package's public ones (`from shared.transport import X`). The host tuning a
program applies beside its session (network thread priorities, GIL switch interval, garbage collector,
signals) is in `shared.host`; the flags several commands share (`--fleet`, `--scenario`, ...) are in
`shared.flags`. The few of their names that programs imported from here before the split still are.
"""

from shared.flags import add_loop_priority_flag, loop_priority_problem
from shared.host import prioritize_network_threads, prompt_callbacks
from shared.transport.flags import add_connection_flags, add_net_priority_flag, connection_from_args
from shared.transport.seam import (
    SIGHTINGS_HISTORY,
    Handle,
    Inbox,
    PresenceEvent,
    Publisher,
    QueryHandler,
    Received,
    Transport,
    key_matches,
)
from shared.transport.zenoh_config import (
    DEFAULT_ROUTER_ENDPOINT,
    MODES,
    ConnectionConfig,
    Mode,
    security_json5,
)
from shared.transport.zenoh_session import RELIABLE_HEARTBEAT_S, ZenohTransport, init_logging, open_transport

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "MODES",
    "RELIABLE_HEARTBEAT_S",
    "SIGHTINGS_HISTORY",
    "ConnectionConfig",
    "Handle",
    "Inbox",
    "Mode",
    "PresenceEvent",
    "Publisher",
    "QueryHandler",
    "Received",
    "Transport",
    "ZenohTransport",
    "add_connection_flags",
    "add_loop_priority_flag",
    "add_net_priority_flag",
    "connection_from_args",
    "init_logging",
    "key_matches",
    "loop_priority_problem",
    "open_transport",
    "prioritize_network_threads",
    "prompt_callbacks",
    "security_json5",
]
