"""Certificates for Basic256Sha256 (Sign & Encrypt) and the PLC's user check.

:func:`make_certificate` writes a self-signed OPC UA application instance certificate (DER)
and its private key (PEM) with the application URI as a subject alternative name, as OPC
10000-6 6.2.2 asks; ``multical gateway make-cert`` runs it for the bridge, the simulator for
itself. The PLC's administrator copies the bridge's certificate into the PLC's trusted
certificates; the bridge pins the PLC's certificate (``server_certificate`` in its config).
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asyncua.crypto import cert_gen
from asyncua.crypto.permission_rules import User, UserRole
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding
from cryptography.x509.oid import ExtendedKeyUsageOID


@dataclass(frozen=True)
class CertificatePair:
    """certificate : DER file; private_key : PEM file (unencrypted: protect it by file mode)."""

    certificate: Path
    private_key: Path


def make_certificate(
    folder: str | Path,
    application_uri: str,
    common_name: str,
    *,
    server: bool = False,
    hosts: tuple[str, ...] = ("localhost", "127.0.0.1"),
    days: int = 730,
    stem: str | None = None,
) -> CertificatePair:
    """Write ``<stem>.der`` and ``<stem>.key.pem`` in ``folder`` (made if missing).

    application_uri : the application's URI (the bridge's config ``application_uri``; it must
    match what the application announces); server : a server certificate (SERVER_AUTH)
    instead of a client one (CLIENT_AUTH); hosts : DNS names / addresses in the certificate.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or ("server" if server else "client")
    key = cert_gen.generate_private_key()
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    names += [x509.DNSName(h) for h in dict.fromkeys((*hosts, socket.gethostname()))]
    use = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
    cert = cert_gen.generate_self_signed_app_certificate(
        key, common_name, {}, names, [use], days=days
    )
    pair = CertificatePair(out / f"{stem}.der", out / f"{stem}.key.pem")
    pair.private_key.write_bytes(cert_gen.dump_private_key_as_pem(key))
    pair.private_key.chmod(0o600)
    pair.certificate.write_bytes(cert.public_bytes(Encoding.DER))
    return pair


class PasswordUsers:
    """The PLC's user manager: one user name and password (asyncua's ``UserManager``).
    ``attempts`` lists every (user name, password) a client activated a session with."""

    def __init__(self, users: dict[str, str]) -> None:
        self._users = dict(users)
        self.attempts: list[tuple[str | None, str | None]] = []

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> User | None:
        self.attempts.append((username, password))
        if username is not None and self._users.get(username) == password:
            return User(role=UserRole.User, name=username)
        return None
