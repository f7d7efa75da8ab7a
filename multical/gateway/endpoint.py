"""Who the PLC is, checked before any credential is sent; and the refusals that name a setting.

:func:`preflight` asks the endpoint what it offers (GetEndpoints, which every OPC UA server
answers on an unsecured channel before any session) and refuses, before the secure channel and
long before the user's password, a server that does not offer ``plc.security`` or that presents
another certificate than the pinned ``plc.server_certificate``. A server that advertises the
pinned certificate without holding its private key cannot open the secure channel; that, an
untrusted client certificate, a refused user or password, a missing namespace or missing nodes
are each turned into one line naming the setting to change (:func:`refusal`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from asyncua import Client, ua
from asyncua.crypto import security_policies
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding

from multical.gateway.config import INSECURE_ANY_CERT, PlcConfig

POLICY_NONE = security_policies.SecurityPolicyNone.URI
POLICY_BASIC256SHA256 = security_policies.SecurityPolicyBasic256Sha256.URI


class Refused(Exception):
    """The PLC session cannot be opened for a reason a setting fixes; ``line`` says which."""

    def __init__(self, line: str) -> None:
        super().__init__(line)
        self.line = line


def wanted(security: str) -> tuple[str, ua.MessageSecurityMode]:
    """The policy URI and message security mode of a ``plc.security`` value."""
    if security == "None":
        return POLICY_NONE, ua.MessageSecurityMode.None_
    if security.endswith("_Sign"):
        return POLICY_BASIC256SHA256, ua.MessageSecurityMode.Sign
    return POLICY_BASIC256SHA256, ua.MessageSecurityMode.SignAndEncrypt


def _describe(ep: ua.EndpointDescription) -> str:
    policy = str(ep.SecurityPolicyUri).rsplit("#", 1)[-1]
    if policy == "None":
        return '"None"'
    mode = {ua.MessageSecurityMode.Sign: "Sign"}.get(ep.SecurityMode, "SignAndEncrypt")
    return f'"{policy}_{mode}"'


def first_certificate(der: bytes) -> bytes:
    """The first certificate of a DER chain (a server may send its chain concatenated)."""
    if len(der) < 2 or der[0] != 0x30:
        return der
    n = der[1]
    if n & 0x80:
        k = n & 0x7F
        return der[: 2 + k + int.from_bytes(der[2 : 2 + k], "big")]
    return der[: 2 + n]


def certificate_der(path: Path) -> bytes:
    """A certificate file (DER or PEM) as DER."""
    raw = path.read_bytes()
    if raw.lstrip().startswith(b"-----BEGIN"):
        return x509.load_pem_x509_certificate(raw).public_bytes(Encoding.DER)
    return first_certificate(raw)


def thumbprint(der: bytes) -> str:
    """The certificate's SHA-1 thumbprint (as OPC UA tools show it), hex."""
    return hashlib.sha1(der, usedforsecurity=False).hexdigest()


def _subject(der: bytes) -> str:
    try:
        return x509.load_der_x509_certificate(der).subject.rfc4514_string()
    except ValueError:
        return "an unreadable certificate"


async def preflight(plc: PlcConfig, timeout_s: float) -> bytes | None:
    """What the endpoint offers, checked: returns the server certificate (DER) to open the
    secure channel with (the pin, or with the waiver the one offered; None for security
    None); raises :class:`Refused` on a policy the PLC does not offer, a certificate other
    than the pinned one or an endpoint that takes no user name while ``plc.user`` is set."""
    probe = Client(plc.endpoint, timeout=timeout_s)
    endpoints = await probe.connect_and_get_server_endpoints()
    uri, mode = wanted(plc.security)
    match = [e for e in endpoints if e.SecurityPolicyUri == uri and e.SecurityMode == mode]
    if not match:
        offers = ", ".join(dict.fromkeys(_describe(e) for e in endpoints)) or "nothing"
        raise Refused(
            f"PLC {plc.endpoint}: security policy mismatch: the PLC offers {offers}, not "
            f'plc.security = "{plc.security}": set plc.security to one it offers, or enable '
            "Basic256Sha256 Sign & Encrypt on the PLC's OPC UA server"
        )
    ep = match[0]
    if plc.user is not None and not any(
        t.TokenType == ua.UserTokenType.UserName for t in ep.UserIdentityTokens or ()
    ):
        raise Refused(
            f"PLC {plc.endpoint}: its {_describe(ep)} endpoint takes no user name and password: "
            "enable user name authentication on the PLC, or remove plc.user"
        )
    if plc.security == "None":
        return None
    offered = first_certificate(bytes(ep.ServerCertificate or b""))
    if plc.server_certificate is None:  # the waiver, said in so many words
        return offered
    pinned = certificate_der(plc.server_certificate)
    if offered != pinned:
        raise Refused(
            f"PLC {plc.endpoint}: certificate pin mismatch: the server presents "
            f"{_subject(offered)} (SHA-1 {thumbprint(offered)}), not the pinned "
            f"plc.server_certificate = {plc.server_certificate} (SHA-1 {thumbprint(pinned)}); "
            "no session opened, no password sent: if the PLC's certificate was renewed, "
            "export it and point plc.server_certificate at it"
        )
    return pinned


def _status_name(exc: BaseException) -> str:
    if isinstance(exc, ua.UaStatusCodeError):
        return str(ua.StatusCode(exc.code).name)
    return ""


UNTRUSTED = {
    "BadCertificateUntrusted",
    "BadSecurityChecksFailed",
    "BadCertificateInvalid",
    "BadCertificateRevoked",
    "BadCertificateIssuerRevoked",
    "BadCertificateRevocationUnknown",
    "BadCertificateIssuerRevocationUnknown",
    "BadCertificateChainIncomplete",
    "BadCertificateUseNotAllowed",
    "BadCertificateIssuerUseNotAllowed",
}
USER_REFUSED = {"BadUserAccessDenied", "BadIdentityTokenRejected", "BadIdentityTokenInvalid"}


def refusal(exc: BaseException, stage: str, plc: PlcConfig) -> str | None:
    """One line naming the setting for a failure while opening a session at ``stage``
    (``secure channel``, ``create session``, ``activate session``); None when no setting
    explains it (the network, a PLC that is down: reconnecting is the answer)."""
    name, at = _status_name(exc), f"PLC {plc.endpoint}"
    if name == "BadCertificateUriInvalid":
        return (
            f"{at}: the PLC refuses the bridge's certificate ({name}): its application URI "
            f"must be plc.application_uri = {plc.application_uri!r}: make one with "
            "multical gateway make-cert DIR --application-uri URI"
        )
    if name == "BadCertificateTimeInvalid":
        return (
            f"{at}: the PLC refuses the bridge's certificate as expired or not yet valid "
            f"({name}): make a new one (multical gateway make-cert) for plc.certificate, or "
            "check the PLC's clock"
        )
    if name in UNTRUSTED and stage in ("secure channel", "create session"):
        cert = plc.certificate
        tp = f" (SHA-1 {thumbprint(certificate_der(cert))})" if cert and cert.exists() else ""
        return (
            f"{at}: untrusted client certificate: the PLC does not trust the bridge's "
            f"plc.certificate = {cert}{tp} ({name}): add it to the PLC's trusted client "
            "certificates (TIA Portal: the OPC UA server's trusted clients; the simulator: "
            "--opcua-trust)"
        )
    if name in USER_REFUSED:
        return (
            f"{at}: the PLC refused user {plc.user!r} ({name}): check plc.user and "
            "plc.password / plc.password_env, and that the user may log in on the PLC"
        )
    if isinstance(exc, ua.UaError) and "certificate mismatch" in str(exc):
        return (
            f"{at}: certificate pin mismatch: the session was answered with another "
            f"certificate than plc.server_certificate = {plc.server_certificate}; no password "
            "sent: export the PLC's certificate and point plc.server_certificate at it"
        )
    if stage == "secure channel" and plc.security != "None":
        if plc.server_certificate is None:
            return (
                f"{at}: the PLC did not open a secure channel with the certificate it offered "
                f"({type(exc).__name__}; {INSECURE_ANY_CERT} = true)"
            )
        return (
            f"{at}: no secure channel with the pinned plc.server_certificate = "
            f"{plc.server_certificate} ({type(exc).__name__}): the server does not hold that "
            "certificate's private key (an impostor, or the PLC's certificate was renewed: "
            "export it again); no password sent"
        )
    return None


def unknown_nodes_line(plc: PlcConfig, missing: list[tuple[str, str]]) -> str:
    """One line for nodes the PLC does not have: ``missing`` is (``[nodes]`` key, NodeId)."""
    listed = ", ".join(f"nodes.{k} = {nid}" for k, nid in missing)
    return (
        f"PLC {plc.endpoint}: unknown nodes (BadNodeIdUnknown): {listed}: add them to the PLC "
        "program, or map each to the PLC's own node in [nodes] (docs/integration-opcua.md)"
    )


def no_namespace_line(plc: PlcConfig, namespaces: list[str]) -> str:
    return (
        f"PLC {plc.endpoint}: the PLC has no namespace plc.namespace_uri = "
        f"{plc.namespace_uri!r} (it has {namespaces}): set plc.namespace_uri to the one its "
        "MultiCal nodes are in"
    )
