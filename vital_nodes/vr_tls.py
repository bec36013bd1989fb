"""The VR teleop's HTTPS: a self-signed certificate made on first start and kept, and access tokens.

WebXR runs only in a secure context (HTTPS, or http://localhost), so teleop_node serves its page and
WebSocket over TLS. Without a certificate of the user's, one is generated with the `cryptography`
package (EC P-256, valid a year, for localhost, 127.0.0.1 and the address served) under
``~/.config/vital/vr/`` (``VITAL_CONFIG`` overrides the folder; the key readable by its owner only)
and reused while it is valid and names that address, so a headset that accepted it once keeps it.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
import socket
from pathlib import Path

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def config_dir() -> Path:
    return Path(os.environ.get("VITAL_CONFIG", Path.home() / ".config" / "vital")) / "vr"


def is_loopback(host: str) -> bool:
    if host in LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    """An access token for a non-loopback server (printed with its URL)."""
    return secrets.token_urlsafe(16)


ANY = ("0.0.0.0", "::")


def lan_address() -> str:
    """This machine's address on the network it routes out of (what a headset on the same Wi-Fi
    dials), else its host name. A UDP socket's connect sends nothing: it only picks the route."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1: any outside address will do
            return probe.getsockname()[0]
    except OSError:
        return socket.gethostname()


def shown_host(host: str) -> str:
    """The host to put in the URL printed for a server bound to ``host``."""
    return "localhost" if is_loopback(host) else (lan_address() if host in ANY else host)


def _names(host: str) -> list[str]:
    names = ["localhost", "127.0.0.1"]
    if host in ANY:  # every interface: name this machine and its LAN address too
        names += [socket.gethostname(), lan_address()]
    else:
        names.append(host)
    return list(dict.fromkeys(names))


def ensure_certificate(host: str, folder: Path | None = None) -> tuple[Path, Path]:
    """(certfile, keyfile) of the kept self-signed certificate for ``host``; made if missing,
    expired within a day, or not naming ``host``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    folder = Path(folder or config_dir())
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    names = _names(host)
    now = datetime.datetime.now(datetime.timezone.utc)
    if cert_path.exists() and key_path.exists():
        try:
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            covered = {str(n) for n in san.get_values_for_type(x509.DNSName)} | \
                {str(n) for n in san.get_values_for_type(x509.IPAddress)}
            if cert.not_valid_after_utc - now > datetime.timedelta(days=1) and set(names) <= covered:
                return cert_path, key_path
        except (ValueError, x509.ExtensionNotFound):
            pass  # unreadable or without names: make a new one
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "VITaL Lab VR teleop")])
    alt_names = []
    for name in names:
        try:
            alt_names.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            alt_names.append(x509.DNSName(name))
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=365))
            .add_extension(x509.SubjectAlternativeName(alt_names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    folder.mkdir(parents=True, exist_ok=True)
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    key_path.chmod(0o600)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path
