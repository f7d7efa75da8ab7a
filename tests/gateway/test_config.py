"""The bridge's config file: a bad entry names its key and the fix, every bad entry of a file
at once; the PLC's certificate pinned unless waived in so many words; None security only when
said; the node map's defaults and overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from multical.cli.main import main
from multical.gateway.config import ConfigErrors, load_config
from multical.gateway.nodes import NodeMap

GOOD = """
[service]
url = "http://127.0.0.1:8000"
token = "mcg_x"
[plc]
endpoint = "opc.tcp://127.0.0.1:4840"
certificate = "c.der"
private_key = "k.pem"
server_certificate = "p.der"
user = "multical"
password = "pw"
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "c.der").write_bytes(b"x")
    (tmp_path / "k.pem").write_bytes(b"x")
    (tmp_path / "p.der").write_bytes(b"x")
    return tmp_path


def _load(folder: Path, text: str) -> object:
    (folder / "cell.toml").write_text(text)
    return load_config(folder / "cell.toml")


def test_a_good_config_resolves_paths_and_defaults(folder: Path) -> None:
    cfg = _load(folder, GOOD)
    assert cfg.plc.security == "Basic256Sha256_SignAndEncrypt"  # type: ignore[attr-defined]
    assert cfg.plc.certificate == folder / "c.der"  # type: ignore[attr-defined]
    assert cfg.plc.server_certificate == folder / "p.der"  # type: ignore[attr-defined]
    assert cfg.plc.warnings() == []  # type: ignore[attr-defined]
    assert cfg.health_file == folder / "cell.health.json"  # type: ignore[attr-defined]
    assert cfg.timing.clock_tolerance_s == 2.0  # type: ignore[attr-defined]
    assert cfg.nodes == NodeMap()  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (('certificate = "c.der"\n', ""), "plc.certificate", "needs certificate and private_key"),
        (("[plc]\n", '[plc]\nsecurity = "Basic128"\n'), "plc.security", "use one of"),
        (('url = "http://127.0.0.1:8000"', 'url = "127.0.0.1"'), "service.url", "give the"),
        (('password = "pw"\n', ""), "plc.password", "give password or password_env"),
        (("[plc]", "[timing]\npoll_s = 0\n[plc]"), "timing.poll_s", "give seconds > 0"),
        (("[plc]", "[nodes]\nstop = 'x'\n[plc]"), "nodes.stop", "unknown signal"),
        (('"c.der"', '"missing.der"'), "plc.certificate", "does not exist"),
    ],
)
def test_bad_entries_name_the_key(
    folder: Path, edit: tuple[str, str], field: str, message: str
) -> None:
    old, new = edit
    text = GOOD.replace(old, new, 1)
    with pytest.raises(ConfigErrors) as info:
        _load(folder, text)
    assert [e.field for e in info.value.errors] == [field]
    assert message in str(info.value.errors[0])


def test_a_secured_session_without_a_pinned_certificate_is_refused(folder: Path) -> None:
    text = GOOD.replace('server_certificate = "p.der"\n', "")
    with pytest.raises(ConfigErrors) as info:
        _load(folder, text)
    (err,) = info.value.errors
    assert err.field == "plc.server_certificate"
    assert "would give the PLC password to any server at the endpoint" in str(err)
    assert "plc.insecure_accept_any_server_certificate = true" in str(err)


def test_the_waiver_must_be_said_and_is_said_back(folder: Path) -> None:
    no_pin = GOOD.replace('server_certificate = "p.der"\n', "")
    waived = no_pin.replace("[plc]\n", "[plc]\ninsecure_accept_any_server_certificate = true\n")
    plc = _load(folder, waived).plc  # type: ignore[attr-defined]
    assert plc.server_certificate is None and plc.insecure_accept_any_server_certificate
    (warning,) = plc.warnings()
    assert warning.startswith("plc.insecure_accept_any_server_certificate = true: the PLC's")
    assert "any server at opc.tcp://127.0.0.1:4840 is accepted and given the PLC password" in (
        warning
    )
    for text, message in [
        (no_pin.replace("[plc]\n", '[plc]\ninsecure_accept_any_server_certificate = "yes"\n'),
         "give true or false"),
        (GOOD.replace("[plc]\n", "[plc]\ninsecure_accept_any_server_certificate = true\n"),
         "remove one of them"),
    ]:  # fmt: skip
        with pytest.raises(ConfigErrors) as info:
            _load(folder, text)
        fields = [e.field for e in info.value.errors]
        assert "plc.insecure_accept_any_server_certificate" in fields, fields
        assert message in str(info.value)


def test_every_error_of_a_file_is_reported_at_once(folder: Path) -> None:
    text = (
        GOOD.replace('url = "http://127.0.0.1:8000"', 'url = "127.0.0.1"')
        .replace('"p.der"', '"missing.der"')
        .replace("[plc]\n", '[plc]\nsecurity = "Basic128"\n')
        + "[timing]\npoll_s = 0\nheartbeat = 1\n[job]\nbatch_size = 0\n[nodes]\nstop = 'x'\n"
    )
    with pytest.raises(ConfigErrors) as info:
        _load(folder, text)
    assert sorted(e.field for e in info.value.errors) == [
        "job.batch_size",
        "nodes.stop",
        "plc.security",
        "plc.server_certificate",
        "service.url",
        "timing.heartbeat",
        "timing.poll_s",
    ]
    message = str(info.value)
    assert message.startswith(f"--config: {folder / 'cell.toml'}: 7 errors:\n  ")
    assert f"plc.server_certificate: {folder / 'missing.der'} does not exist" in message


def test_security_none_must_be_said_and_needs_no_certificate(folder: Path) -> None:
    text = GOOD.replace('certificate = "c.der"\nprivate_key = "k.pem"\n', 'security = "None"\n')
    assert _load(folder, text).plc.security == "None"  # type: ignore[attr-defined]


def test_node_overrides_take_nodeids_and_paths(folder: Path) -> None:
    text = GOOD + '[nodes]\nstop_flag = "ns=3;s=DB_MultiCal.StopFlag"\nrobot_state = "Cell.State"\n'
    nodes = _load(folder, text).nodes  # type: ignore[attr-defined]
    assert nodes.stop_flag == "ns=3;s=DB_MultiCal.StopFlag" and nodes.robot_state == "Cell.State"
    assert nodes.node_id(nodes.stop_flag, 2).NamespaceIndex == 3
    assert nodes.node_id(nodes.robot_state, 2).to_string() == "ns=2;s=Cell.State"


def test_the_command_names_a_missing_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["gateway", "opcua", "--config", str(tmp_path / "none.toml")]) == 2
    assert "--config: " in capsys.readouterr().err


def test_make_cert_writes_a_client_certificate(tmp_path: Path) -> None:
    assert main(["gateway", "make-cert", str(tmp_path), "--application-uri", "urn:x:gw"]) == 0
    cert = x509.load_der_x509_certificate((tmp_path / "client.der").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "urn:x:gw" in san.get_values_for_type(x509.UniformResourceIdentifier)
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
    assert (tmp_path / "client.key.pem").stat().st_mode & 0o077 == 0
