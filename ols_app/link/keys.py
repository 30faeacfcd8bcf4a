"""CURVE key files for the station link: generate, load, list; the security settings.

A key pair is two ZeroMQ certificate files in one directory: ``NAME.key`` (public, safe to
copy) and ``NAME.key_secret`` (public and secret key, readable by its owner only). A
station's allow-list is a directory of the ``*.key`` public certificates of the clients it
accepts; a client needs its own pair and the station's public certificate.

Key folders (what ``--keys DIR`` of the worker and the console mean):

- station: ``DIR/<station>.key_secret`` and ``DIR/allowed/*.key`` (server_security);
- overview or console: its one ``DIR/<name>.key_secret`` and every station's
  ``DIR/<station>.key`` (client_security).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.utils import z85

from ols_app.link.errors import LinkError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name) or name.endswith((".key", ".key_secret")):
        raise LinkError(f"key name {name!r}: expected 1-64 letters, digits, '_', '.' or '-' "
                        "(starting with a letter or digit; no path separators)", reason="key")
    return name


def generate_keypair(directory: str | os.PathLike, name: str, *,
                     overwrite: bool = False) -> tuple[Path, Path]:
    """Write NAME.key and NAME.key_secret into `directory` (created if missing).

    Returns (public_path, secret_path). Existing files are kept unless overwrite=True, so
    a station's identity is not replaced by accident. The secret file is made mode 0600.
    """
    _check_name(name)
    folder = Path(directory)
    public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
    existing = [p for p in (public, secret) if p.exists()]
    if existing and not overwrite:
        raise LinkError(f"key file {existing[0]} exists; pass overwrite (--force) to replace it",
                        reason="key")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        pub_file, sec_file = zmq.auth.create_certificates(folder, name)
        os.chmod(sec_file, 0o600)
    except OSError as exc:
        raise LinkError(f"cannot write key files into {folder}: {exc.strerror or exc}",
                        reason="key") from None
    return Path(pub_file), Path(sec_file)


def _check_key(path: Path, key: bytes | None, what: str) -> bytes:
    try:
        ok = key is not None and len(key) == 40 and len(z85.decode(key)) == 32
    except (ValueError, KeyError, TypeError, IndexError):
        ok = False
    if not ok:
        raise LinkError(f"key file {path}: the {what} key is not a 40-character Z85 CURVE key",
                        reason="key")
    return bytes(key)  # type: ignore[arg-type]


def _load(path: str | os.PathLike) -> tuple[Path, bytes, bytes | None]:
    p = Path(path)
    if not p.is_file():
        raise LinkError(f"key file {p} does not exist (create one with `ols keys generate`)",
                        reason="key")
    try:
        public, secret = zmq.auth.load_certificate(p)
    except (OSError, ValueError, IndexError) as exc:
        raise LinkError(f"key file {p} is not a ZeroMQ certificate ({exc})", reason="key") from None
    return p, _check_key(p, public, "public"), secret


def load_keypair(secret_path: str | os.PathLike) -> tuple[bytes, bytes]:
    """(public, secret) Z85 keys from a NAME.key_secret certificate; LinkError if unusable."""
    p, public, secret = _load(secret_path)
    if secret is None:
        raise LinkError(f"key file {p} holds no secret key (expected the NAME.key_secret file)",
                        reason="key")
    secret = _check_key(p, secret, "secret")
    if zmq.curve_public(secret) != public:
        raise LinkError(f"key file {p}: the public key does not belong to the secret key",
                        reason="key")
    return public, secret


def load_public(path: str | os.PathLike) -> bytes:
    """The Z85 public key of a certificate file (NAME.key or NAME.key_secret)."""
    return _load(path)[1]


@dataclass(frozen=True)
class KeyInfo:
    """One certificate found by list_keys."""

    name: str
    public_key: str          # Z85
    public_path: Path | None
    secret_path: Path | None


def list_keys(directory: str | os.PathLike) -> list[KeyInfo]:
    """The key pairs and public certificates in `directory`, sorted by name."""
    folder = Path(directory)
    if not folder.is_dir():
        raise LinkError(f"key directory {folder} does not exist", reason="key")
    found: dict[str, dict[str, Path]] = {}
    for p in folder.iterdir():
        if p.suffix == ".key":
            found.setdefault(p.stem, {})["public"] = p
        elif p.suffix == ".key_secret":
            found.setdefault(p.stem, {})["secret"] = p
    out = []
    for name in sorted(found):
        paths = found[name]
        key = load_public(paths.get("public") or paths["secret"])
        out.append(KeyInfo(name, key.decode("ascii"), paths.get("public"), paths.get("secret")))
    return out


def allowed_keys(allow_dir: str | os.PathLike) -> list[bytes]:
    """The public keys of the *.key certificates in an allow-list directory (must hold one)."""
    folder = Path(allow_dir)
    if not folder.is_dir():
        raise LinkError(f"allow-list directory {folder} does not exist", reason="key")
    keys = [load_public(p) for p in sorted(folder.glob("*.key"))]
    if not keys:
        raise LinkError(f"allow-list directory {folder} holds no *.key public certificates "
                        "(copy the clients' NAME.key files there)", reason="key")
    return keys


@dataclass(frozen=True)
class LinkSecurity:
    """CURVE settings of one end of a link.

    secret_path: this end's NAME.key_secret. public_path: its NAME.key (optional: the
    secret certificate holds the public key too). A station sets allow_dir (the clients'
    public certificates it accepts); a client sets server_public_path (the station's .key).
    """

    secret_path: Path
    public_path: Path | None = None
    allow_dir: Path | None = None
    server_public_path: Path | None = None

    @classmethod
    def server(cls, secret_path: str | os.PathLike, allow_dir: str | os.PathLike) -> "LinkSecurity":
        return cls(secret_path=Path(secret_path), allow_dir=Path(allow_dir))

    @classmethod
    def client(cls, secret_path: str | os.PathLike,
               server_public_path: str | os.PathLike) -> "LinkSecurity":
        return cls(secret_path=Path(secret_path), server_public_path=Path(server_public_path))

    def server_key_for(self, station: str) -> bytes:
        """The station's public key: server_public_path itself, or if that is a directory
        (one client setting for many stations), its ``<station>.key``."""
        if self.server_public_path is None:
            raise LinkError("client security needs server_public_path (the station's .key public "
                            "certificate, or a directory of <station>.key files)", reason="key")
        path = Path(self.server_public_path)
        if path.is_dir():
            path = path / f"{_check_name(station)}.key"
        return load_public(path)

    def keypair(self) -> tuple[bytes, bytes]:
        """(public, secret) of this end, checked against public_path when that is given."""
        public, secret = load_keypair(self.secret_path)
        if self.public_path is not None and load_public(self.public_path) != public:
            raise LinkError(f"key files {self.public_path} and {self.secret_path} are not one pair",
                            reason="key")
        return public, secret


def server_security(keys_dir: str | os.PathLike, station: str) -> LinkSecurity:
    """A station's settings from its key folder: ``<station>.key_secret`` and ``allowed/*.key``
    (both checked now, so a bad folder is reported at start-up)."""
    folder = Path(keys_dir)
    secret = folder / f"{_check_name(station)}.key_secret"
    load_keypair(secret)
    allowed_keys(folder / "allowed")
    return LinkSecurity.server(secret, folder / "allowed")


def client_security(keys_dir: str | os.PathLike, name: str | None = None) -> LinkSecurity:
    """An overview's or console's settings from its key folder: its own ``<name>.key_secret``
    (without name: the only *.key_secret there) and the stations' ``<station>.key`` files."""
    folder = Path(keys_dir)
    if not folder.is_dir():
        raise LinkError(f"key directory {folder} does not exist", reason="key")
    if name is not None:
        secret = folder / f"{_check_name(name)}.key_secret"
    else:
        found = sorted(folder.glob("*.key_secret"))
        if len(found) != 1:
            names = ", ".join(p.name for p in found) or "none"
            raise LinkError(f"key directory {folder}: expected exactly one *.key_secret (this client's "
                            f"pair), found {names}; name the pair to use", reason="key")
        secret = found[0]
    load_keypair(secret)
    return LinkSecurity.client(secret, folder)


__all__ = ["generate_keypair", "load_keypair", "load_public", "list_keys", "allowed_keys",
           "server_security", "client_security", "KeyInfo", "LinkSecurity"]
