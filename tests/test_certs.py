"""`trundle certs` (tools.runtime.certs): a CA and role certificates that verify, and that Zenoh's mutual TLS accepts: a
client with a role certificate reaches another through a TLS router, a client with none cannot connect."""

from __future__ import annotations

import ipaddress
import json
import stat
import threading
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from tests.support.procs import free_port
from tools.runtime import certs
from tools.runtime.router import router_config
from trundle.transport import tls_config, zenoh_config

WAIT_S = 20.0  # [s] for a subscription to reach a publisher through the router


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_the_ca_signs_one_certificate_per_role_named_by_its_cn_with_private_keys_0600(tmp_path):
    assert certs.main([str(tmp_path), "--robot", "r1", "--role", "laptop", "--host", "10.0.0.2",
                       "--host", "base.local"]) == 0
    ca = cert(tmp_path / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    processes = [f"r1.{p}" for p in ("emu", "bridge", "localization", "control", "launcher")]
    assert sorted(f.stem for f in tmp_path.glob("*.crt")) == sorted(["ca", "router", "base", "laptop", *processes])
    for role in ("r1.control", "base", "laptop"):
        leaf = cert(tmp_path / f"{role}.crt")
        leaf.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert leaf.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "base.local"}
        assert set(san.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"),
                                                                 ipaddress.ip_address("10.0.0.2")}
        eku = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert stat.S_IMODE((tmp_path / f"{role}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    before = (tmp_path / "base.crt").read_bytes()
    assert certs.main([str(tmp_path)]) == 2  # never overwritten without --force
    assert (tmp_path / "base.crt").read_bytes() == before
    assert certs.main([str(tmp_path), "--force"]) == 0 and (tmp_path / "base.crt").read_bytes() != before
    assert certs.main([str(tmp_path / "x"), "--role", "ca"]) == 2  # a role may not take the CA's files


def tls_session(mode: str, endpoints: list[str], certs_dir: Path | None, role: str) -> zenoh.Session:
    conf = router_config(endpoints, []) if mode == "router" else zenoh_config([], endpoints, mode=mode)
    if certs_dir is not None:
        tls_config(conf, str(certs_dir), role)
    return zenoh.open(conf)


def test_zenoh_mutual_tls_admits_role_certificates_and_refuses_a_client_without_one(tmp_path):
    certs.write_certs(tmp_path, ["router", "robot", "base"], [])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = tls_session("router", [endpoint], tmp_path, "router")
    try:
        robot = tls_session("client", [endpoint], tmp_path, "robot")
        base = tls_session("client", [endpoint], tmp_path, "base")
        try:
            got: list[bytes] = []
            arrived = threading.Event()
            sub = robot.declare_subscriber("robot/goal_pose", lambda s: (got.append(s.payload.to_bytes()),
                                                                        arrived.set()))
            deadline = time.monotonic() + WAIT_S
            while not arrived.is_set() and time.monotonic() < deadline:
                base.put("robot/goal_pose", b"goal")
                arrived.wait(0.2)
            assert got and got[0] == b"goal"  # authenticated both ways, routed
            sub.undeclare()
        finally:
            robot.close()
            base.close()
        with pytest.raises(zenoh.ZError):  # no certificate: the TLS handshake fails, nothing connects
            tls_session("client", [endpoint], None, "")
        other = tmp_path / "other"  # a certificate from another CA: refused as well
        certs.write_certs(other, ["robot"], [])
        with pytest.raises(zenoh.ZError):
            conf = tls_config(zenoh_config([], [endpoint], mode="client"), str(other), "robot")
            conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tmp_path / "ca.crt")))
            zenoh.open(conf)
    finally:
        router.close()
