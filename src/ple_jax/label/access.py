"""Who may do what in the labelling app, and which requests reach it at all.

Identity (`mode="tokens"`, the default): every participant has a secret token (`new_token`: 32 random bytes,
URL-safe), handed out as a link `http://host:port/#token=…` (a fragment: the browser never sends it in a
URL, so it stays out of access logs and Referer headers; the page sends it as `Authorization: Bearer …`).
The store keeps only its SHA-256 (`token_hash`; a 256-bit random secret needs no salt or slow hash). A
participant's token acts for that participant only; the experimenter token (held in memory by the server,
never stored) creates participants, reads everyone's progress, exports and sees the survey results, and may
adapt on someone's behalf, but never labels, votes or writes a criterion for anyone. `mode="none"` is the
old name-only local mode for one person at one machine: no tokens, loopback only.

Requests (both modes), checked before any view runs:
- Host: the Host header must name the bound address (`allowed_hosts`), so a page of another site whose
  name is rebound to 127.0.0.1 (DNS rebinding) gets nothing;
- Origin, or Referer when Origin is absent: a state-changing request must come from the app's own origin
  (`http://` + Host); a request with neither (curl, urllib, the simulated people) is let through;
- Content-Type: a POST must say application/json, which a cross-site form or `no-cors` fetch cannot send.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import ipaddress
import secrets
import socket
from typing import Literal
from urllib.parse import urlsplit

from ple_jax.errors import PleInputError, require

MODES = ("tokens", "none")
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class Unauthorized(PleInputError):
    """No token, or one nobody was given: HTTP 401."""


class Forbidden(PleInputError):
    """A valid token asking for something it may not do, or a request from another origin: HTTP 403."""


class WrongHost(PleInputError):
    """A Host header that is not the server's own address (DNS rebinding): HTTP 400."""


class WrongContentType(PleInputError):
    """A POST body that does not say it is JSON: HTTP 415."""


def new_token() -> str:
    """A fresh secret: secrets.token_urlsafe(32), 43 characters."""
    return secrets.token_urlsafe(32)


def token_hash(token: str) -> str:
    """SHA-256 of the token (hex): what the store keeps instead of the token."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host == "localhost"


def _with_port(name: str, port: int) -> set[str]:
    name = name.lower()
    if ":" in name and not name.startswith("["):
        name = f"[{name}]"  # an IPv6 address in a Host header
    return {f"{name}:{port}"} | ({name} if port == 80 else set())


def allowed_hosts(host: str, port: int, extra: tuple[str, ...] = ()) -> frozenset[str]:
    """Host header values that name this server bound at host:port: the address itself, the loopback
    names when bound to loopback, this machine's name and addresses when bound to every interface
    (0.0.0.0 / ::), and `extra` names (e.g. a lab machine's DNS name), each with the port."""
    names = {host}
    if is_loopback(host) or host in ("0.0.0.0", "::", ""):
        names |= {"127.0.0.1", "localhost", "::1"}
    if host in ("0.0.0.0", "::", ""):
        hostname = socket.gethostname()
        names |= {hostname, socket.getfqdn()}
        try:
            names |= {a[4][0] for a in socket.getaddrinfo(hostname, None)}
        except OSError:
            pass
    names |= set(extra)
    out: set[str] = set()
    for n in names:
        out |= _with_port(n, port)
    return frozenset(out)


@dataclasses.dataclass(frozen=True)
class Identity:
    """Who a request acts as: a participant (user_id, name), the experimenter, or anyone (mode "none")."""

    role: Literal["participant", "experimenter", "local"]
    user_id: int | None = None
    name: str | None = None


class Access:
    """The app's access policy: mode, the experimenter token's hash, and the Host names it answers to
    (set by `bind` once the server has its port)."""

    def __init__(self, mode: str = "tokens", experimenter_token: str | None = None, extra_hosts: tuple[str, ...] = ()):
        require(mode in MODES, f"auth must be one of {MODES}, got {mode!r}")
        require(experimenter_token is None or len(experimenter_token) >= 16, "the experimenter token must have at least 16 characters")
        self.mode = mode
        self._experimenter = None if experimenter_token is None else token_hash(experimenter_token)
        self.extra_hosts = tuple(extra_hosts)
        self.hosts: frozenset[str] | None = None

    def bind(self, host: str, port: int) -> None:
        require(self.mode == "tokens" or is_loopback(host), f"--auth none serves one machine: bind it to loopback, not {host}")
        self.hosts = allowed_hosts(host, port, self.extra_hosts)

    def is_experimenter(self, token: str) -> bool:
        return self._experimenter is not None and hmac.compare_digest(token_hash(token), self._experimenter)

    # ----- request checks (before any view) -----

    def check_host(self, host_header: str | None) -> None:
        if self.hosts is None:
            raise WrongHost("the server is not bound to an address yet")
        if (host_header or "").lower() not in self.hosts:
            raise WrongHost(f"Host {host_header!r} is not this server's address; open the app by its own address "
                            f"(a page that reaches it under another name is refused)")

    def check_origin(self, method: str, host_header: str, origin: str | None, referer: str | None) -> None:
        """A state-changing request from a browser must come from http://<Host>."""
        if method not in UNSAFE_METHODS:
            return
        own = f"http://{host_header}".lower()
        if origin is not None:
            if origin.lower() != own:
                raise Forbidden(f"cross-site request refused: Origin {origin!r} is not {own!r}")
        elif referer is not None:
            p = urlsplit(referer)
            if f"{p.scheme}://{p.netloc}".lower() != own:
                raise Forbidden(f"cross-site request refused: Referer from {p.scheme}://{p.netloc}, not {own!r}")

    @staticmethod
    def check_content_type(method: str, mimetype: str) -> None:
        if method in UNSAFE_METHODS and mimetype != "application/json":
            raise WrongContentType(f"Content-Type must be application/json, got {mimetype or 'none'!r}")
