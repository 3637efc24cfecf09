"""The SSRF guard: which targets are refused, the allow list, and a connection pinned to
the checked address (Host header and TLS certificate check kept for the name)."""

from __future__ import annotations

import datetime as dt
import ipaddress
import socket
import ssl
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpcore
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from app.notify import ssrf
from app.notify.ssrf import Guard, Refused, Unresolvable, parse_allow
from tests.notify.receiver import Receiver, receiving

NOBODY: frozenset[ssrf.Address] = frozenset()


def guard(allow: str = "", resolver: ssrf.Resolver = ssrf.system_resolver,
          own: frozenset[ssrf.Address] = NOBODY) -> Guard:
    return Guard(parse_allow(allow), resolver=resolver, own_addresses=lambda: own)


@pytest.mark.parametrize(("url", "why"), [
    ("http://169.254.169.254/latest/meta-data/", "169.254.169.254 is a link-local address"),
    # AWS's IPv6 metadata is unique-local, Alibaba's in the shared 100.64.0.0/10
    ("http://[fd00:ec2::254]/latest/meta-data/", "fd00:ec2::254 is a cloud metadata"),
    ("http://100.100.100.200/latest/meta-data/", "100.100.100.200 is a cloud metadata"),
    ("http://127.0.0.1:5432/", "127.0.0.1 is a loopback address"),
    ("http://localhost:8000/", "127.0.0.1 is a loopback address (localhost resolves to it)"),
    ("http://2130706433/", "127.0.0.1 is a loopback address"),
    ("http://[::1]/", "::1 is a loopback address"),
    ("http://[::ffff:127.0.0.1]/", "127.0.0.1 is a loopback address"),
    ("http://[fe80::1]/", "fe80::1 is a link-local address"),
    # IPv6 transition addresses lead to the IPv4 address inside them
    ("http://[2002:7f00:1::]/", "a loopback address inside a 6to4 address (127.0.0.1)"),
    ("http://[2002:a9fe:a9fe::1]/", "link-local address (cloud metadata services live there) "
                                    "inside a 6to4 address (169.254.169.254)"),
    ("http://[64:ff9b::7f00:1]/", "a loopback address inside a NAT64 address (127.0.0.1)"),
    ("http://[64:ff9b:1::a9fe:a9fe]/", "inside a NAT64 address (169.254.169.254)"),
    ("http://[2001:0:4136:e378:8000:63bf:80ff:fffe]/",
     "a loopback address inside a Teredo address (127.0.0.1)"),
    ("http://0.0.0.0:8000/", "0.0.0.0 is an unspecified address"),
    ("http://0.1.2.3/", "0.1.2.3 is an unspecified address"),
    ("http://224.0.0.251/", "224.0.0.251 is a multicast address"),
    ("http://240.0.0.1/", "240.0.0.1 is a reserved address"),
    ("ftp://192.168.1.10/", "only http and https"),
    ("file:///etc/passwd", "only http and https"),
    ("http:///no-host", "has no host"),
    ("http://user:pass@192.168.1.10/", "credentials in the URL"),
    ("http://[::1", "not a valid URL"),
])
def test_internal_targets_are_refused(url: str, why: str) -> None:
    with pytest.raises(Refused) as info:
        guard().check(url)
    assert why in str(info.value)
    if "address" in why:
        assert "OBJMAP_WEBHOOK_ALLOW" in str(info.value)


@pytest.mark.parametrize("url", [
    "http://192.168.1.20:8123/api/webhook/objmap",  # Home Assistant on the LAN
    "https://10.0.0.5/hook", "http://172.16.0.9/", "http://[fd12:3456::1]:8080/x",
    "http://100.64.0.1/", "https://93.184.215.14/",
    "http://[2002:c0a8:114::1]/",  # 6to4 of a LAN address
])
def test_lan_and_public_targets_are_fine(url: str) -> None:
    target = guard().check(url)
    assert target.addresses == (str(ipaddress.ip_address(target.host)),)


def test_the_service_own_addresses_are_refused() -> None:
    own = frozenset({ipaddress.ip_address("192.168.1.5")})
    with pytest.raises(Refused, match=r"192\.168\.1\.5 is an address of this service's own"):
        guard(own=own).check("http://192.168.1.5:8000/api/v1/sites")
    assert guard("192.168.1.5:8123", own=own).check("http://192.168.1.5:8123/").addresses
    # and the real host's: every interface address found, loopback among them
    found = ssrf.local_addresses()
    assert ipaddress.ip_address("127.0.0.1") in found
    for address in found:
        with pytest.raises(Refused):
            host = f"[{address}]" if address.version == 6 else str(address)
            Guard().check(f"http://{host}/")


def test_a_name_that_does_not_resolve() -> None:
    with pytest.raises(Unresolvable, match="does not resolve"):
        guard().check("http://no-such-host.invalid/")


def test_the_allow_list() -> None:
    assert guard("127.0.0.1").check("http://127.0.0.1:5432/").addresses == ("127.0.0.1",)
    assert guard("127.0.0.1").check("http://localhost:5432/").addresses == ("127.0.0.1",)
    assert guard("localhost").check("http://LOCALHOST./").addresses == ("127.0.0.1",)
    assert guard("127.0.0.0/8").check("http://127.3.2.1/").addresses == ("127.3.2.1",)
    assert guard("169.254.169.254").check("http://169.254.169.254/").addresses
    assert guard("[::1]:9000").check("http://[::1]:9000/").addresses == ("::1",)
    for allow, url in [("127.0.0.1:8123", "http://127.0.0.1:8124/"),
                       ("localhost", "http://127.0.0.1/"),  # the name, not its address
                       ("127.0.0.2", "http://127.0.0.1/"),
                       ("10.0.0.0/8", "http://169.254.169.254/")]:
        with pytest.raises(Refused):
            guard(allow).check(url)
    rules = parse_allow(" 127.0.0.1 , ha.local:8123,10.0.0.0/8,[::1]:9000,, ::1 ")
    assert [(r.name, str(r.network) if r.network else None, r.port) for r in rules] == [
        (None, "127.0.0.1/32", None), ("ha.local", None, 8123), (None, "10.0.0.0/8", None),
        (None, "::1/128", 9000), (None, "::1/128", None)]
    for bad in ("10.0.0.0/33", "host:99999", "host:x", "[::1]9000", "a b"):
        with pytest.raises(ValueError, match="OBJMAP_WEBHOOK_ALLOW entry"):
            parse_allow(bad)


def test_only_the_checked_addresses_of_a_name_are_used() -> None:
    """A name with an internal and an allowed address: only the allowed one is kept (and
    the request is pinned to it), never the metadata address."""
    def resolver(host: str, port: int) -> list[str]:
        return ["169.254.169.254", "192.168.1.20"]
    assert guard(resolver=resolver).check("http://mixed.example/").addresses == (
        "192.168.1.20",)


class Counting:
    def __init__(self, *addresses: str) -> None:
        self.addresses = list(addresses)
        self.calls: list[str] = []

    def __call__(self, host: str, port: int) -> list[str]:
        self.calls.append(host)
        return list(self.addresses)


def test_the_connection_is_pinned_to_the_checked_address() -> None:
    """``hook.example`` does not exist in DNS: the request reaches the receiver only
    because it connects to the address the guard checked, while its Host header keeps
    the name; the name is resolved once."""
    resolver = Counting("127.0.0.1")
    with receiving() as receiver:
        g = guard("127.0.0.1", resolver)
        target = g.check(receiver.url("/pinned", host="hook.example"))
        answer = g.post(target, b"{}", {"content-type": "application/json"}, 2.0)
        assert answer.status == 200
        [request] = receiver.requests
        assert request.headers["host"] == f"hook.example:{receiver.port}"
        assert request.path == "/pinned"
    assert resolver.calls == ["hook.example"]


def test_no_proxy_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HTTP_PROXY", "http://169.254.169.254:3128")
    monkeypatch.setenv("ALL_PROXY", "http://169.254.169.254:3128")
    with receiving() as receiver:
        g = guard("127.0.0.1")
        assert g.post(g.check(receiver.url()), b"{}", {}, 2.0).status == 200
        assert len(receiver.requests) == 1


@pytest.fixture(scope="module")
def certificate(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """A self-signed certificate for ``hook.example``."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "hook.example")])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("hook.example")]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    folder = tmp_path_factory.mktemp("tls")
    cert_file, key_file = folder / "cert.pem", folder / "key.pem"
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_file.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    yield cert_file, key_file


def test_tls_keeps_the_name_for_sni_and_the_certificate(certificate: tuple[Path, Path]
                                                        ) -> None:
    cert_file, key_file = certificate
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(cert_file, key_file)
    names: list[str | None] = []
    server.sni_callback = lambda sock, name, ctx: names.append(name)  # type: ignore[assignment,func-returns-value]
    client = ssl.create_default_context(cafile=str(cert_file))
    with receiving(tls=server) as receiver:
        g = guard("127.0.0.1", Counting("127.0.0.1"))
        target = g.check(receiver.url("/tls", host="hook.example"))
        assert g.post(target, b"{}", {}, 2.0, client).status == 200
        assert names == ["hook.example"]
        assert receiver.requests[0].headers["host"] == f"hook.example:{receiver.port}"
        # a name the certificate does not hold, pinned to the same address: refused by TLS
        wrong = g.check(receiver.url("/tls", host="other.example"))
        with pytest.raises(httpcore.ConnectError) as info:
            g.post(wrong, b"{}", {}, 2.0, client)
        assert ssrf.describe_error(info.value, 2.0) == "TLS certificate not valid for the host"
        assert len(receiver.requests) == 1


def test_receiver_is_reachable_on_loopback_only_when_allowed() -> None:
    """The receiver used by these tests is refused without OBJMAP_WEBHOOK_ALLOW."""
    receiver = Receiver()
    try:
        with pytest.raises(Refused, match="loopback"):
            Guard().check(receiver.url())
        assert Guard(parse_allow("127.0.0.1")).check(receiver.url()).addresses == (
            "127.0.0.1",)
    finally:
        receiver.close()


def test_a_trickling_receiver_cannot_hold_a_send_past_its_deadline() -> None:
    """Each read may wait the timeout; a receiver answering a byte at a time within it
    held the one dispatcher (every site's notifications) for as long as it liked."""
    answer = b"HTTP/1.1 204 No Content\r\nContent-Length: 0\r\n\r\n"
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def trickle() -> None:
        conn, _ = server.accept()
        with conn:
            conn.recv(65536)
            for byte in answer:
                if stop.wait(0.05):
                    return
                conn.sendall(bytes([byte]))

    thread = threading.Thread(target=trickle, daemon=True)
    thread.start()
    try:
        g = guard("127.0.0.1")
        target = g.check(f"http://127.0.0.1:{server.getsockname()[1]}/slow")
        began = time.monotonic()
        with pytest.raises(httpcore.TimeoutException):
            g.post(target, b"{}", {"content-type": "application/json"}, 0.2)
        assert time.monotonic() - began < 1.0
    finally:
        stop.set()
        server.close()
        thread.join(5.0)
