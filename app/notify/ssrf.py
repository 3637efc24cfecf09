"""The SSRF guard of outgoing webhooks: which targets may be called, and calling them.

A target must be ``http`` or ``https``. Its name is resolved once; every address it
resolves to is checked, and addresses on loopback, link-local (``169.254.0.0/16`` and
``fe80::/10``: cloud metadata services live there, as do AWS's ``fd00:ec2::254`` and
Alibaba's ``100.100.100.200``), unspecified, multicast, reserved, or
belonging to this host's own interfaces are refused, and so are IPv6 transition addresses
(6to4, Teredo, NAT64) whose IPv4 address inside is one of those, unless the operator
allows them in ``OBJMAP_WEBHOOK_ALLOW``. Private LAN addresses (``192.168.x.x``,
``10.x``, ``fd00::/8``) are fine: Home Assistant lives there.

The request then goes to one of the checked addresses (``PinnedBackend``): the name is
not resolved again, so a DNS answer that changes between the check and the connection
(DNS rebinding) cannot redirect it. The request keeps its ``Host`` header, and TLS its
SNI and certificate check, for the name. Redirects are never followed (httpcore does not
follow any), proxies from the environment are not used, and response bodies are never
read.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import itertools
import socket
import ssl
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpcore
import httpx

from app.settings import Settings

Address = ipaddress.IPv4Address | ipaddress.IPv6Address
Network = ipaddress.IPv4Network | ipaddress.IPv6Network
Resolver = Callable[[str, int], list[str]]

# 0.0.0.0/8 ("this network") reaches the host itself on Linux; ipaddress calls it private
_THIS_NETWORK = ipaddress.ip_network("0.0.0.0/8")
_LOCAL_CACHE_SECONDS = 30.0
TOTAL_TIMEOUT_FACTOR = 2.0
"""A request's whole time, in timeouts: what the dispatcher's lease allows for one send."""
# cloud metadata services outside link-local: AWS's IPv6 one is unique-local (fd00::/8,
# otherwise allowed for LANs), Alibaba Cloud's is in the shared 100.64.0.0/10
_METADATA = frozenset({ipaddress.ip_address("fd00:ec2::254"),
                       ipaddress.ip_address("100.100.100.200")})
# NAT64 prefixes (RFC 6052 well-known, RFC 8215 local use): the last 32 bits are an IPv4
# address that the translator connects to
_NAT64 = (ipaddress.ip_network("64:ff9b::/96"), ipaddress.ip_network("64:ff9b:1::/48"))


class Refused(ValueError):
    """The target may not be called; the text says why, and never holds a secret."""


class Unresolvable(Refused):
    """The target's name does not resolve (maybe for now: deliveries retry it)."""


@dataclass(frozen=True)
class Rule:
    """One entry of ``OBJMAP_WEBHOOK_ALLOW``: a host name, an address, or a CIDR block,
    optionally with a port."""

    name: str | None = None
    network: Network | None = None
    port: int | None = None

    def allows(self, host: str, port: int, address: Address) -> bool:
        if self.port is not None and self.port != port:
            return False
        if self.name is not None:
            return host == self.name
        return self.network is not None and address in self.network


def parse_allow(text: str) -> tuple[Rule, ...]:
    """``"127.0.0.1, homeassistant.local:8123, 10.0.0.0/8, [::1]:9000"`` as rules."""
    rules = []
    for entry in filter(None, (e.strip() for e in text.split(","))):
        rules.append(_rule(entry))
    return tuple(rules)


def _rule(entry: str) -> Rule:
    def fail(why: str) -> ValueError:
        return ValueError(f"OBJMAP_WEBHOOK_ALLOW entry {entry!r}: {why}")

    if "/" in entry:
        try:
            return Rule(network=ipaddress.ip_network(entry, strict=False))
        except ValueError:
            raise fail("not a CIDR block like 10.0.0.0/8") from None
    try:  # an address alone (IPv6 ones hold colons, so before host:port)
        return Rule(network=ipaddress.ip_network(_address(entry.strip("[]"))))
    except ValueError:
        pass
    host, port = entry, None
    if entry.startswith("["):
        inside, _, rest = entry[1:].partition("]")
        if not rest.startswith(":"):
            raise fail("write an IPv6 address with a port as [::1]:8080")
        host, port_text = inside, rest[1:]
        port = _port(port_text, fail)
    elif entry.count(":") == 1:
        host, port_text = entry.split(":")
        port = _port(port_text, fail)
    try:
        return Rule(network=ipaddress.ip_network(_address(host)), port=port)
    except ValueError:
        pass
    name = _normal_host(host)
    if not name or any(c in name for c in " @?#"):
        raise fail("not a host name, host:port, address or CIDR block")
    return Rule(name=name, port=port)


def _port(text: str, fail: Callable[[str], ValueError]) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise fail(f"port {text!r} is not a number from 1 to 65535")
    return int(text)


def _address(text: str) -> Address:
    address = ipaddress.ip_address(text)
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped
    return address


def _normal_host(host: str) -> str:
    return host.strip().rstrip(".").lower()


def embedded_ipv4(address: Address) -> tuple[str, ipaddress.IPv4Address] | None:
    """The IPv4 address an IPv6 transition address leads to (6to4, Teredo, NAT64), with
    the mechanism's name: a gateway would carry the request there."""
    if not isinstance(address, ipaddress.IPv6Address):
        return None
    if address.sixtofour is not None:
        return "6to4", address.sixtofour
    if address.teredo is not None:
        return "Teredo", address.teredo[1]
    for prefix in _NAT64:
        if address in prefix:
            return "NAT64", ipaddress.IPv4Address(int(address) & 0xFFFFFFFF)
    return None


def why_refused(address: Address, own: frozenset[Address]) -> str | None:
    """Why a connection to ``address`` is refused by default, or None (an IPv6 transition
    address is judged by the IPv4 address inside it too)."""
    inner = embedded_ipv4(address)
    if inner is not None:
        reason = why_refused(inner[1], own)
        if reason is not None:
            return f"{reason} inside a {inner[0]} address ({inner[1]})"
    if address.is_loopback:
        return "a loopback address"
    if address.is_link_local:
        return "a link-local address (cloud metadata services live there)"
    if address in _METADATA:
        return "a cloud metadata service's address"
    if address.is_unspecified or address in _THIS_NETWORK:
        return "an unspecified address"
    if address.is_multicast:
        return "a multicast address"
    if address.is_reserved:
        return "a reserved address"
    if address in own:
        return "an address of this service's own host"
    return None


def system_resolver(host: str, port: int) -> list[str]:
    """Every address ``host`` resolves to, in the resolver's order, once each."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    seen: list[str] = []
    for _family, _type, _proto, _name, sockaddr in infos:
        text = str(sockaddr[0]).split("%")[0]
        if text not in seen:
            seen.append(text)
    return seen


@dataclass(frozen=True)
class Target:
    """A checked URL: the addresses to connect to, in order, and what the request keeps."""

    url: httpx.URL
    host: str
    port: int
    addresses: tuple[str, ...]


class Guard:
    """Checks targets against the rules, and sends requests to checked addresses only."""

    def __init__(self, allow: Sequence[Rule] = (), *, resolver: Resolver = system_resolver,
                 own_addresses: Callable[[], frozenset[Address]] | None = None) -> None:
        self.allow = tuple(allow)
        self.resolver = resolver
        self.own_addresses = own_addresses or local_addresses

    @classmethod
    def from_settings(cls, settings: Settings) -> Guard:
        return cls(parse_allow(settings.webhook_allow))

    def check(self, url: str) -> Target:
        """Parse ``url``, resolve its host once, and keep the addresses that may be called.

        Raises ``Refused`` (``Unresolvable`` when the name does not resolve)."""
        parsed = parse_url(url)
        host = _normal_host(parsed.host)
        port = parsed.port or (443 if parsed.scheme == "https" else 80)
        try:
            literal: Address | None = _address(host)
        except ValueError:
            literal = None
        if literal is not None:
            resolved = [str(literal)]
        else:
            try:
                resolved = self.resolver(host, port)
            except (OSError, UnicodeError, ValueError):
                raise Unresolvable(f"the host {host!r} does not resolve") from None
            if not resolved:
                raise Unresolvable(f"the host {host!r} does not resolve")
        own = self.own_addresses()
        usable: list[str] = []
        refusals: list[str] = []
        for text in resolved:
            address = _address(text)
            why = why_refused(address, own)
            if why is None or any(rule.allows(host, port, address) for rule in self.allow):
                usable.append(str(address))
            else:
                refusals.append(f"{address} is {why}")
        if not usable:
            via = "" if literal is not None else f" ({host} resolves to it)"
            raise Refused(f"refused: {refusals[0]}{via}; the operator may allow it in "
                          "OBJMAP_WEBHOOK_ALLOW")
        return Target(parsed, host, port, tuple(usable))

    def post(self, target: Target, body: bytes, headers: dict[str, str], timeout: float,
             ssl_context: ssl.SSLContext | None = None) -> Answer:
        """POST ``body`` to the checked target; the answer's status and headers only."""
        url = target.url
        # every read may wait ``timeout``, so a receiver trickling its answer a byte at a
        # time would hold the one dispatcher for days: the whole request has a deadline
        deadline = time.monotonic() + TOTAL_TIMEOUT_FACTOR * timeout
        pool = httpcore.ConnectionPool(
            ssl_context=ssl_context or default_ssl_context(),
            network_backend=PinnedBackend(target.addresses, deadline), max_connections=1,
            retries=0,
        )
        request_headers = [(k.encode("latin-1"), v.encode("latin-1")) for k, v in
                           headers.items()]
        with pool, pool.stream(
            "POST",
            httpcore.URL(scheme=url.raw_scheme, host=url.raw_host, port=url.port,
                         target=url.raw_path),
            headers=request_headers, content=body,
            extensions={"timeout": {"connect": timeout, "read": timeout,
                                    "write": timeout, "pool": timeout}},
        ) as response:
            return Answer(response.status, {
                k.decode("latin-1").lower(): v.decode("latin-1")
                for k, v in response.headers
            })


@dataclass(frozen=True)
class Answer:
    """What a receiver said: the status and headers (names lowercase); no body, ever."""

    status: int
    headers: dict[str, str]


def parse_url(url: str) -> httpx.URL:
    """The URL if it is an absolute http(s) URL with a host and no credentials."""
    try:
        parsed = httpx.URL(url)
        host = parsed.host
    except (httpx.InvalidURL, UnicodeError, ValueError, TypeError):
        raise Refused("not a valid URL") from None
    if parsed.scheme not in ("http", "https"):
        raise Refused("only http and https URLs can receive webhooks")
    if not host:
        raise Refused("the URL has no host")
    if parsed.userinfo:
        raise Refused("credentials in the URL are not supported (the signature "
                      "authenticates the sender; use a secret path if you need one)")
    return parsed


class PinnedBackend(httpcore.NetworkBackend):
    """Connects to the checked addresses, whatever host name the request names; with a
    ``deadline`` (``time.monotonic()``), no connect, read or write waits beyond it."""

    def __init__(self, addresses: Iterable[str], deadline: float | None = None) -> None:
        self.addresses = tuple(addresses)
        self.deadline = deadline
        self._backend = httpcore.SyncBackend()

    def connect_tcp(self, host: str, port: int, timeout: float | None = None,
                    local_address: str | None = None,
                    socket_options: Iterable[Any] | None = None) -> httpcore.NetworkStream:
        last: Exception | None = None
        for address in self.addresses:
            try:
                stream = self._backend.connect_tcp(
                    address, port, timeout=_within(self.deadline, timeout,
                                                   httpcore.ConnectTimeout),
                    local_address=local_address, socket_options=socket_options)
            except (httpcore.ConnectError, httpcore.ConnectTimeout) as exc:
                last = exc
                continue
            return stream if self.deadline is None else _DeadlineStream(stream, self.deadline)
        assert last is not None
        raise last

    def connect_unix_socket(self, path: str, timeout: float | None = None,
                            socket_options: Iterable[Any] | None = None
                            ) -> httpcore.NetworkStream:
        raise httpcore.ConnectError("unix sockets are not webhook targets")

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def _within(deadline: float | None, timeout: float | None,
            error: type[httpcore.TimeoutException]) -> float | None:
    """``timeout`` cut to what is left before ``deadline``; ``error`` once it has passed."""
    if deadline is None:
        return timeout
    left = deadline - time.monotonic()
    if left <= 0:
        raise error("the request's deadline passed")
    return left if timeout is None else min(timeout, left)


class _DeadlineStream(httpcore.NetworkStream):
    """A stream whose every read and write ends by the request's deadline."""

    def __init__(self, stream: httpcore.NetworkStream, deadline: float) -> None:
        self._stream = stream
        self.deadline = deadline

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._stream.read(max_bytes, _within(self.deadline, timeout,
                                                    httpcore.ReadTimeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._stream.write(buffer, _within(self.deadline, timeout, httpcore.WriteTimeout))

    def close(self) -> None:
        self._stream.close()

    def start_tls(self, ssl_context: ssl.SSLContext, server_hostname: str | None = None,
                  timeout: float | None = None) -> httpcore.NetworkStream:
        stream = self._stream.start_tls(ssl_context, server_hostname,
                                        _within(self.deadline, timeout,
                                                httpcore.ConnectTimeout))
        return _DeadlineStream(stream, self.deadline)

    def get_extra_info(self, info: str) -> Any:
        return self._stream.get_extra_info(info)


_ssl_context: ssl.SSLContext | None = None


def default_ssl_context() -> ssl.SSLContext:
    """httpx's verified TLS context (certifi, or ``SSL_CERT_FILE``), made once."""
    global _ssl_context
    if _ssl_context is None:
        _ssl_context = httpx.create_ssl_context()
    return _ssl_context


def describe_error(exc: BaseException, timeout: float) -> str:
    """A short text for a failed request, from its kind only: never a receiver's bytes."""
    if isinstance(exc, httpcore.TimeoutException):
        return f"timed out after {timeout:g} s"
    if isinstance(exc, httpcore.ConnectError):
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, ssl.SSLCertVerificationError):
            return "TLS certificate not valid for the host"
        if isinstance(cause, ssl.SSLError):
            return "TLS handshake failed"
        code = getattr(cause, "errno", None)
        if code == errno.ECONNREFUSED:
            return "connection refused"
        if code in (errno.EHOSTUNREACH, errno.ENETUNREACH):
            return "host unreachable"
        return "connection failed"
    if isinstance(exc, httpcore.RemoteProtocolError):
        return "the receiver's answer is not valid HTTP/1.1"
    if isinstance(exc, httpcore.NetworkError):
        return "connection lost"
    return f"request failed ({type(exc).__name__})"


# ---------------------------------------------------------------- this host's addresses

_own: tuple[float, frozenset[Address]] | None = None
_own_lock = threading.Lock()


def local_addresses() -> frozenset[Address]:
    """The addresses of this host's interfaces (cached for a few seconds): a webhook
    must not call the service itself, or a neighbour listening only on the host."""
    global _own
    with _own_lock:
        now = time.monotonic()
        if _own is None or now - _own[0] > _LOCAL_CACHE_SECONDS:
            _own = (now, frozenset(_gather_local()))
        return _own[1]


def _gather_local() -> set[Address]:
    found: set[Address] = set()
    found.update(_fib_trie_local(Path("/proc/net/fib_trie")))
    found.update(_if_inet6(Path("/proc/net/if_inet6")))
    try:
        for text in system_resolver(socket.gethostname(), 0):
            found.add(_address(text))
    except (OSError, UnicodeError, ValueError):
        pass
    for family, probe in ((socket.AF_INET, "192.0.2.1"), (socket.AF_INET6, "2001:db8::1")):
        # the source address of the default route (connect on UDP sends nothing)
        try:
            with socket.socket(family, socket.SOCK_DGRAM) as s:
                s.connect((probe, 9))
                found.add(_address(str(s.getsockname()[0]).split("%")[0]))
        except (OSError, ValueError):
            pass
    return found


def _fib_trie_local(path: Path) -> set[Address]:
    """Linux's local IPv4 addresses: the ``/32 host LOCAL`` leaves of ``fib_trie``."""
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return set()
    found: set[Address] = set()
    for previous, line in itertools.pairwise(lines):
        if line.strip() == "/32 host LOCAL":
            with contextlib.suppress(ValueError):
                found.add(ipaddress.ip_address(previous.strip().lstrip("|-+ ")))
    return found


def _if_inet6(path: Path) -> set[Address]:
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return set()
    found: set[Address] = set()
    for line in lines:
        hexed = line.split()[0] if line.split() else ""
        if len(hexed) == 32:
            with contextlib.suppress(ValueError):
                found.add(ipaddress.IPv6Address(int(hexed, 16)))
    return found
