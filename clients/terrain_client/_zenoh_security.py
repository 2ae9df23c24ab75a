"""`ZenohSecurity`: the credentials a robot shows the service's Zenoh (user/password, TLS, mutual TLS).

Zenoh's own mechanisms (zenoh 1.x `transport.auth.usrpwd` and `transport.link.tls`), set on the
client's session config: a service with a usrpwd dictionary or mutual TLS refuses a session
without them before any query or sample goes through. See docs/zenoh.md, "Security".
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ._exceptions import InvalidInput

__all__ = ["ZenohSecurity", "add_security_arguments", "security_from_args"]


@dataclass(frozen=True, kw_only=True)
class ZenohSecurity:
    """User/password (the service's `TERRAIN_ZENOH_DICTIONARY_FILE` holds `user:password`) and/or TLS.

    `tls_root_ca` verifies the service's certificate on `tls/` endpoints; `tls_cert` + `tls_key` are the
    robot's own certificate, shown when the service requires mutual TLS. Paths are PEM files.
    """

    user: str | None = None
    password: str | None = field(default=None, repr=False)
    tls_root_ca: str | Path | None = None
    tls_cert: str | Path | None = None
    tls_key: str | Path | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if bool(self.user) != (self.password is not None and self.password != ""):
            raise InvalidInput("Zenoh user and password go together: give both or neither")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise InvalidInput("tls_cert and tls_key go together: give both or neither")
        for name in ("tls_root_ca", "tls_cert", "tls_key"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise InvalidInput(f"{name} {str(path)!r} is not a file")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> ZenohSecurity | None:
        """From TERRAIN_ZENOH_USER, _PASSWORD, _TLS_ROOT_CA, _TLS_CERT, _TLS_KEY; None when none is set."""
        env = os.environ if environ is None else environ
        values = {name: env.get(f"TERRAIN_ZENOH_{name.upper()}") or None for name in _FIELDS}
        return cls(**values) if any(v is not None for v in values.values()) else None

    def config_items(self) -> list[tuple[str, str]]:
        """(config path, JSON value) pairs for `zenoh.Config.insert_json5`."""
        items: list[tuple[str, str]] = []
        if self.user:
            items += [
                ("transport/auth/usrpwd/user", json.dumps(self.user)),
                ("transport/auth/usrpwd/password", json.dumps(self.password)),
            ]
        if self.tls_root_ca is not None:
            items.append(("transport/link/tls/root_ca_certificate", json.dumps(str(self.tls_root_ca))))
        if self.tls_cert is not None:  # Zenoh shows a client certificate only with enable_mtls
            items += [
                ("transport/link/tls/connect_certificate", json.dumps(str(self.tls_cert))),
                ("transport/link/tls/connect_private_key", json.dumps(str(self.tls_key))),
                ("transport/link/tls/enable_mtls", "true"),
            ]
        return items


_FIELDS = ("user", "password", "tls_root_ca", "tls_cert", "tls_key")


def add_security_arguments(parser: argparse.ArgumentParser) -> None:
    """--zenoh-user, --zenoh-tls-root-ca, --zenoh-tls-cert, --zenoh-tls-key; the password only from the environment
    (TERRAIN_ZENOH_PASSWORD), so it never shows in a process list."""
    env = os.environ.get
    parser.add_argument(
        "--zenoh-user",
        default=env("TERRAIN_ZENOH_USER"),
        help="Zenoh user (or TERRAIN_ZENOH_USER); the password is read from TERRAIN_ZENOH_PASSWORD",
    )
    parser.add_argument(
        "--zenoh-tls-root-ca",
        default=env("TERRAIN_ZENOH_TLS_ROOT_CA"),
        help="PEM CA that signed the service's certificate (tls/ endpoints)",
    )
    parser.add_argument(
        "--zenoh-tls-cert",
        default=env("TERRAIN_ZENOH_TLS_CERT"),
        help="PEM client certificate, for a service with mutual TLS",
    )
    parser.add_argument("--zenoh-tls-key", default=env("TERRAIN_ZENOH_TLS_KEY"), help="its private key")


def security_from_args(args: argparse.Namespace) -> ZenohSecurity | None:
    values = {
        "user": args.zenoh_user,
        "password": os.environ.get("TERRAIN_ZENOH_PASSWORD") or None,
        "tls_root_ca": args.zenoh_tls_root_ca,
        "tls_cert": args.zenoh_tls_cert,
        "tls_key": args.zenoh_tls_key,
    }
    return ZenohSecurity(**values) if any(v is not None for v in values.values()) else None
