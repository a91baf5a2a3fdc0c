"""Connection strings, MAVSDK style and pymavlink style, parsed into a typed spec.

Accepted (HOST may be a name or IPv4 address; an empty listen host means 0.0.0.0):

- listen (learn the peer from the first datagram, reply to it): ``udpin://HOST:PORT``,
  ``udpin:HOST:PORT``, and the older ``udp://HOST:PORT`` / ``udp:HOST:PORT`` (``udp://:14540``)
- send to a known address: ``udpout://HOST:PORT``, ``udpout:HOST:PORT``
- serial: ``serial:///dev/ttyACM0:921600``, ``serial:/dev/ttyACM0:921600``,
  ``/dev/ttyACM0:921600``, ``/dev/ttyACM0,921600`` (baud defaults to 57600, like MAVSDK)
- replay a recorded log: ``tlog:PATH`` or any ``PATH.tlog``
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from planning.errors import InputError

Kind = Literal["udpin", "udpout", "serial", "tlog"]
DEFAULT_BAUD = 57600


@dataclass(frozen=True, slots=True)
class ConnectionSpec:
    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    path: str = ""

    def __str__(self) -> str:
        if self.kind in ("udpin", "udpout"):
            return f"{self.kind}://{self.host}:{self.port}"
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"tlog:{self.path}"


def _host_port(text: str, original: str, listen: bool) -> tuple[str, int]:
    host, sep, port_s = text.rpartition(":")
    if not sep:
        raise InputError(f"connection {original!r}: expected HOST:PORT after the scheme")
    host = host.strip("[]")
    if not host:
        if not listen:
            raise InputError(f"connection {original!r}: udpout needs a host")
        host = "0.0.0.0"
    try:
        port = int(port_s)
    except ValueError:
        raise InputError(f"connection {original!r}: port {port_s!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise InputError(f"connection {original!r}: port {port} not in 1..65535")
    return host, port


def _serial(text: str, original: str) -> ConnectionSpec:
    for sep in (",", ":"):
        dev, found, baud_s = text.rpartition(sep)
        if found and baud_s.isdigit():
            baud = int(baud_s)
            if baud <= 0:
                break
            return ConnectionSpec("serial", device=dev, baud=baud)
    if not text or ":" in text.rsplit("/", 1)[-1] or "," in text:
        raise InputError(f"connection {original!r}: expected serial://DEVICE[:BAUD]")
    return ConnectionSpec("serial", device=text, baud=DEFAULT_BAUD)


def parse_connection(text: str) -> ConnectionSpec:
    """Parse a connection string (see module doc); InputError names what is wrong."""
    s = text.strip()
    if not s:
        raise InputError("connection string is empty")
    if s.startswith("/dev/"):
        return _serial(s, text)
    scheme, sep, rest = s.partition(":")
    if not sep:
        if s.endswith(".tlog"):
            return ConnectionSpec("tlog", path=s)
        raise InputError(f"connection {text!r}: expected e.g. udpin://0.0.0.0:14540")
    if rest.startswith("//"):
        rest = rest[2:]
    scheme = scheme.lower()
    if scheme in ("udpin", "udp"):
        host, port = _host_port(rest, text, listen=True)
        return ConnectionSpec("udpin", host=host, port=port)
    if scheme == "udpout":
        host, port = _host_port(rest, text, listen=False)
        return ConnectionSpec("udpout", host=host, port=port)
    if scheme == "serial":
        return _serial(rest, text)
    if scheme == "tlog":
        if not rest:
            raise InputError(f"connection {text!r}: tlog needs a path")
        return ConnectionSpec("tlog", path=rest)
    if s.endswith(".tlog"):
        return ConnectionSpec("tlog", path=s)
    raise InputError(
        f"connection {text!r}: unknown scheme {scheme!r} (use udpin://, udpout://, serial://, tlog:)"
    )
