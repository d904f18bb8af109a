"""The bus helper (library): one place that opens a Zenoh session, publishes and subscribes
typed messages, does request/reply over publications, and handles liveliness.

Loopback only by default: explicit tcp/127.0.0.1 endpoints, multicast scouting off. Every
process but the router is a Zenoh *client* of the router started by `sgtm bus`, so every
publication passes the router and the recorder's `sgtm/**` subscription sees all of it.
"""

from services.bus.session import (
    DEFAULT_BUS,
    Bus,
    BusError,
    BusTimeout,
    MissingServices,
    RemoteError,
    ServiceGone,
    bus_endpoints,
    default_cell,
    zenoh_config,
)
from services.bus.service import Service, add_bus_args, run_service, setup_logging, stop_on_signals
from services.bus.tls import add_tls_arg, export_tls

__all__ = [
    "DEFAULT_BUS",
    "Bus",
    "BusError",
    "BusTimeout",
    "MissingServices",
    "RemoteError",
    "Service",
    "ServiceGone",
    "add_bus_args",
    "add_tls_arg",
    "export_tls",
    "bus_endpoints",
    "default_cell",
    "run_service",
    "setup_logging",
    "stop_on_signals",
    "zenoh_config",
]
