"""Zenoh configurations for the target, the host and an optional router.

Defaults are safe on one machine and need no file:

=========  =========================================================================
role       default (no file, no option)
=========  =========================================================================
target     ``mode: "peer"``, listens on ``tcp/127.0.0.1:7447`` only, connects to nothing
host       ``mode: "client"``, connects to ``tcp/127.0.0.1:7447``, listens on nothing
router     ``mode: "router"``, listens on the endpoints given (no default: say where)
=========  =========================================================================

In every default multicast scouting is off (nothing is sent to or heard from
the LAN) and the link lease is :data:`DEFAULT_LEASE_MS` (2000 ms), so a hung
process (SIGSTOPped, wedged) is noticed in about 1.5-2 s instead of zenoh's
10 s: its liveliness token's DELETE reaches the others after the lease. A
killed process is noticed at once (its TCP connection closes).

Why these modes (measured with eclipse-zenoh 1.10 on loopback):

* a ``peer`` target accepts ``client`` hosts directly, so one machine needs no
  router process; its queryables, token and publications were visible to a
  client the moment ``zenoh.open`` returned (open 1-2 ms, first liveliness
  get 0.4 ms);
* a ``client`` host fails at once (about 1 ms) with a clear error when nothing
  listens on its endpoint, where a ``peer`` host waits about 500 ms and then
  opens anyway, seeing nothing; clients also reconnect by themselves;
* a client connects to only *one* of its endpoints, so to reach several
  targets either run a router (``deploy/zenoh/router.json5``, targets and hosts
  as its clients: ``client-of-router.json5``) or make the host a peer
  (``host_config(connect=[...], mode="peer")``).

Where a configuration comes from (first that applies wins):

1. ``path``, the CLI's ``--zenoh FILE``;
2. the file named by the environment variable :data:`ENV_VAR`
   (``HBOX_ZENOH_CONFIG``);
3. the defaults above.

A file is taken as zenoh reads it (``zenoh.Config.from_file``; ``.json5``,
``.json`` or ``.yaml``), with one safety net: if it does not say whether
multicast scouting is enabled, it is disabled. Explicit ``listen=`` /
``connect=`` / ``lease_ms=`` arguments (CLI options) then override the file's
values. Any problem (missing file, JSON5 syntax, unknown key, bad endpoint)
raises :class:`~hapticbox.common.errors.NetConfigError` naming the file or
option and zenoh's reason.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

import zenoh
from hapticbox.common.errors import NetConfigError

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_LEASE_MS",
    "ENV_VAR",
    "Endpoints",
    "config_source",
    "endpoints_of",
    "host_config",
    "load_config",
    "router_config",
    "target_config",
]

#: the environment variable naming a zenoh JSON5 file (the CLI's ``--zenoh`` wins over it).
ENV_VAR: Final = "HBOX_ZENOH_CONFIG"
#: where the target listens and the host connects by default: loopback only.
DEFAULT_ENDPOINT: Final = "tcp/127.0.0.1:7447"
#: the default link lease, ms: a hung peer is declared gone after about this long.
DEFAULT_LEASE_MS: Final = 2000

#: one endpoint (``"tcp/127.0.0.1:7447"``) or several.
Endpoints = str | Sequence[str]

_RUST_LOCATION = re.compile(r"\s+at /\S+:\d+\.?$")


def _reason(exc: BaseException) -> str:
    """Zenoh's error text without the Rust source location it ends with."""
    return _RUST_LOCATION.sub("", str(exc).strip()) or type(exc).__name__


def _as_list(endpoints: Endpoints, what: str) -> list[str]:
    if isinstance(endpoints, str):
        items: list[object] = [endpoints]
    elif isinstance(endpoints, Sequence):
        items = list(endpoints)
    else:
        raise NetConfigError(f"{what}: expected an endpoint or a list of them, got {endpoints!r}")
    for item in items:
        if not isinstance(item, str) or "/" not in item:
            raise NetConfigError(
                f"{what}: invalid endpoint {item!r} (expected <protocol>/<address>, "
                f"e.g. {DEFAULT_ENDPOINT!r})"
            )
    return [str(item) for item in items]


def _insert(config: zenoh.Config, key: str, value: object, source: str) -> None:
    """``config.insert_json5(key, <value as JSON>)``; NetConfigError naming ``source`` on refusal."""
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise NetConfigError(f"{source}: cannot set {key} = {json.dumps(value)}: {_reason(exc)}") from None


def config_source(path: str | os.PathLike[str] | None = None) -> Path | None:
    """The file a configuration comes from: ``path``, else ``$HBOX_ZENOH_CONFIG``, else None.

    An empty environment variable counts as unset.
    """
    if path is not None:
        return Path(path)
    env = os.environ.get(ENV_VAR, "").strip()
    return Path(env) if env else None


def load_config(path: str | os.PathLike[str]) -> zenoh.Config:
    """Read a zenoh configuration file; NetConfigError naming the file and the reason.

    Multicast scouting is disabled unless the file enables it explicitly.
    """
    p = Path(path)
    if not p.is_file():
        reason = "is a directory" if p.is_dir() else "no such file"
        raise NetConfigError(f"zenoh config {str(p)!r}: {reason}")
    try:
        p.open("rb").close()
    except OSError as exc:
        raise NetConfigError(f"zenoh config {str(p)!r}: cannot read ({exc.strerror})") from None
    try:
        config = zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        raise NetConfigError(f"zenoh config {str(p)!r}: {_reason(exc)}") from None
    if json.loads(config.get_json("scouting/multicast/enabled")) is None:
        _insert(config, "scouting/multicast/enabled", False, f"zenoh config {str(p)!r}")
    return config


def _base(
    path: str | os.PathLike[str] | None, defaults: Mapping[str, object], role: str
) -> tuple[zenoh.Config, str, bool]:
    """The file's config (or the defaults), a name for error messages, and whether a file was used."""
    source = config_source(path)
    if source is not None:
        where = f"zenoh config {str(source)!r}"
        if path is None:
            where += f" (from ${ENV_VAR})"
        try:
            return load_config(source), where, True
        except NetConfigError as exc:
            if path is None:
                raise NetConfigError(f"{exc} (from ${ENV_VAR})") from None
            raise
    config = zenoh.Config()
    where = f"{role} zenoh defaults"
    for key, value in defaults.items():
        _insert(config, key, value, where)
    return config, where, False


def _overrides(
    config: zenoh.Config,
    where: str,
    listen: Endpoints | None = None,
    connect: Endpoints | None = None,
    lease_ms: int | None = None,
    mode: str | None = None,
) -> zenoh.Config:
    if mode is not None:
        _insert(config, "mode", mode, f"{where}, mode option")
    if listen is not None:
        _insert(config, "listen/endpoints", _as_list(listen, f"{where}, listen option"), where)
    if connect is not None:
        _insert(config, "connect/endpoints", _as_list(connect, f"{where}, connect option"), where)
    if lease_ms is not None:
        if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms <= 0:
            raise NetConfigError(f"{where}: lease must be a positive int of ms, got {lease_ms!r}")
        _insert(config, "transport/link/tx/lease", lease_ms, where)
    return config


def _common_defaults(lease_ms: int) -> dict[str, object]:
    return {
        "scouting/multicast/enabled": False,
        "transport/link/tx/lease": lease_ms,
    }


def target_config(
    path: str | os.PathLike[str] | None = None,
    listen: Endpoints | None = None,
    *,
    connect: Endpoints | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """The target daemon's configuration.

    Args:
        path: a zenoh JSON5 file (the CLI's ``--zenoh``); else ``$HBOX_ZENOH_CONFIG``;
            else the defaults: peer, listening on ``tcp/127.0.0.1:7447`` only.
        listen: endpoint(s) to listen on instead of the file's or the default.
        connect: endpoint(s) to connect to (e.g. a router) instead of the file's
            (default: none).
        lease_ms: the link lease, ms (default :data:`DEFAULT_LEASE_MS` without a
            file; a file's own value otherwise).
    """
    defaults = {
        "mode": "peer",
        "listen/endpoints": [DEFAULT_ENDPOINT],
        "connect/endpoints": [],
        **_common_defaults(DEFAULT_LEASE_MS),
    }
    config, where, _ = _base(path, defaults, "target")
    return _overrides(config, where, listen=listen, connect=connect, lease_ms=lease_ms)


def host_config(
    path: str | os.PathLike[str] | None = None,
    connect: Endpoints | None = None,
    *,
    mode: str | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """The host's configuration.

    Args:
        path: a zenoh JSON5 file (the CLI's ``--zenoh``); else ``$HBOX_ZENOH_CONFIG``;
            else the defaults: client of ``tcp/127.0.0.1:7447``, listening on nothing.
        connect: endpoint(s) to connect to instead of the file's or the default.
        mode: ``"client"``, ``"peer"`` or ``"router"`` instead of the file's or the
            default (a client uses only one of its endpoints; a peer uses all).
            A peer host made here listens on nothing.
        lease_ms: the link lease, ms (default :data:`DEFAULT_LEASE_MS` without a file).
    """
    defaults = {
        "mode": "client",
        "connect/endpoints": [DEFAULT_ENDPOINT],
        "listen/endpoints": [],
        **_common_defaults(DEFAULT_LEASE_MS),
    }
    config, where, _ = _base(path, defaults, "host")
    return _overrides(config, where, connect=connect, lease_ms=lease_ms, mode=mode)


def router_config(listen: Endpoints, *, lease_ms: int = DEFAULT_LEASE_MS) -> zenoh.Config:
    """A router listening on ``listen`` only (say ``tcp/0.0.0.0:7447`` to serve a LAN).

    Multicast scouting is off; targets and hosts reach it with ``connect``.
    """
    config = zenoh.Config()
    where = "router zenoh config"
    _insert(config, "mode", "router", where)
    _insert(config, "connect/endpoints", [], where)
    for key, value in _common_defaults(lease_ms).items():
        _insert(config, key, value, where)
    return _overrides(config, where, listen=listen, lease_ms=lease_ms)


def endpoints_of(config: zenoh.Config) -> tuple[list[str], list[str]]:
    """``(listen, connect)`` endpoints of a configuration, for messages.

    Zenoh may hold either a list or a per-mode map (``{"router": [...], "peer": [...]}``);
    a map is reduced to the list of the config's mode (``peer`` if unset).
    """
    mode = json.loads(config.get_json("mode")) or "peer"

    def pick(key: str) -> list[str]:
        value = json.loads(config.get_json(key))
        if isinstance(value, dict):
            value = value.get(mode, [])
        return [str(v) for v in value or []]

    return pick("listen/endpoints"), pick("connect/endpoints")


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``proto/host:port[#...]``) listens on the loopback interface only.

    ``0.0.0.0``, ``[::]``, a LAN address or a host name other than ``localhost`` are not.
    A unix socket or a serial line is local, so it counts as loopback.
    """
    import ipaddress

    proto, _, rest = endpoint.partition("/")
    if proto in ("unixsock-stream", "unixpipe", "serial", "vsock"):
        return True
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
