"""Device URIs from the deployment file, and opening serial-like ports from them.

Forms: ``serial:///dev/ttyUSB0?baud=9600&parity=E``, ``socket://host:4000``,
``sim://[name]?k=v``, ``gige://<camera id>``, ``cv://0``, ``file://clip.mp4`` (relative)
or ``file:///abs/clip.mp4``, ``gpsd://host:2947``. A bare path such as ``/dev/ttyUSB0``
means ``serial://`` of that path.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import parse_qsl, urlsplit

from ols_app.errors import ConfigError, DeviceError

KNOWN_SCHEMES = ("serial", "socket", "sim", "gige", "cv", "file", "gpsd", "rfc2217")


@dataclass(frozen=True)
class DeviceURI:
    scheme: str
    target: str  # path, host:port, camera id or index
    params: dict[str, str] = field(default_factory=dict)
    text: str = ""

    @property
    def host_port(self) -> tuple[str, int]:
        host, _, port = self.target.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"device URI {self.text!r}: expected host:port, got {self.target!r}")
        return host, int(port)

    def param(self, key: str, default=None, cast=str):
        if key not in self.params:
            return default
        try:
            return cast(self.params[key])
        except ValueError:
            raise ConfigError(
                f"device URI {self.text!r}: parameter {key}={self.params[key]!r} is not a valid "
                f"{cast.__name__}"
            ) from None


def parse_device_uri(text: str, kind: str = "device", allowed: tuple[str, ...] | None = None) -> DeviceURI:
    """Parse a device URI; `kind` names the device in error messages."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"{kind} URI: expected a non-empty string such as 'serial:///dev/ttyUSB0', got {text!r}")
    text = text.strip()
    if text.startswith("/") or text.upper().startswith("COM"):
        text = "serial://" + text
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    allowed = allowed or KNOWN_SCHEMES
    if scheme not in allowed:
        raise ConfigError(
            f"{kind} URI {text!r}: unknown scheme {scheme or '(none)'!r}; expected one of "
            + ", ".join(f"{s}://" for s in allowed)
        )
    target = (parts.netloc + parts.path) if scheme in ("file", "serial") else (parts.netloc or parts.path)
    if scheme in ("socket", "gpsd", "rfc2217") and ":" not in parts.netloc:
        raise ConfigError(f"{kind} URI {text!r}: expected {scheme}://host:port")
    if scheme in ("serial", "file", "gige", "cv") and not target:
        raise ConfigError(f"{kind} URI {text!r}: nothing after {scheme}://")
    params = dict(parse_qsl(parts.query, keep_blank_values=True))
    return DeviceURI(scheme, target, params, text)


_PARITY = {"N": "N", "E": "E", "O": "O", "M": "M", "S": "S"}


def open_serial_port(uri: DeviceURI | str, baud: int = 9600, timeout: float = 0.5, **defaults):
    """Open a `serial://`, `socket://` or `rfc2217://` URI as a pyserial port.

    URI parameters ``baud``, ``bytesize``, ``parity``, ``stopbits`` override the defaults.
    A missing port or refused connection is a DeviceError that names the URI.
    """
    import serial  # pyserial

    if isinstance(uri, str):
        uri = parse_device_uri(uri, allowed=("serial", "socket", "rfc2217"))
    baud = uri.param("baud", baud, int)
    bytesize = uri.param("bytesize", defaults.get("bytesize", 8), int)
    parity = uri.param("parity", defaults.get("parity", "N")).upper()
    stopbits = uri.param("stopbits", defaults.get("stopbits", 1), float)
    if parity not in _PARITY:
        raise ConfigError(f"device URI {uri.text!r}: parity must be one of N, E, O, M, S, got {parity!r}")
    url = uri.target if uri.scheme == "serial" else f"{uri.scheme}://{uri.target}"
    try:
        # pyserial's socket:// write raises when its timer expired even after the bytes went
        # out, so a process starved of CPU for a moment would see a failed write: writes get
        # a longer allowance than reads (a few bytes never fill a real port's buffer)
        port = serial.serial_for_url(url, do_not_open=True, timeout=timeout, write_timeout=max(timeout, 2.0))
        if uri.scheme == "serial":
            port.baudrate = baud
            port.bytesize = bytesize
            port.parity = parity
            port.stopbits = stopbits if stopbits != 1.0 else 1
        port.open()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"cannot open {uri.text!r}: {exc}") from exc
    return port
