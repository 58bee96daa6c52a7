"""`trundle certs DIR`: a certificate authority and one certificate per role, for Zenoh's mutual TLS.

One ECDSA P-256 key and CA-signed certificate per role (router, base, each robot process), its CN the role that
Zenoh's access control matches; `trundle.transport.tls_config` puts them into a session's config.
Details: docs/tools.md#certs
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import logging
import os
import sys
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from trundle import acl

DESCRIPTION = """\
`trundle certs DIR`: a certificate authority and one certificate per role, for Zenoh's mutual TLS.

    trundle certs DIR [--robot NS ...] [--role NAME ...] [--host NAME_OR_IP ...] [--days N] [--force]

The roles: router, base, and for each robot namespace NS (--robot, default robot) one per process of the robot,
NS.emu, NS.bridge, NS.localization, NS.control and NS.launcher (the access control lets each publish only
what it owns, `trundle.acl`); --role adds any other name.
Writes DIR/ca.crt and DIR/ca.key (the CA, CN trundle-ca), and for each role DIR/ROLE.crt and DIR/ROLE.key: an ECDSA
P-256 key and a certificate signed by the CA with CN = the role (what Zenoh's access control matches, as
`cert_common_names`), good for TLS server and client alike, with subjectAltNames localhost, 127.0.0.1 and every
--host (the names or addresses the router is reached at: a certificate must name the address used to connect).
Keys are written 0600 and never overwritten without --force. Keep ca.key off the robot: only the certificates and
the role's own key go there. The same with the openssl CLI, per role:

    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 825 -subj /CN=trundle-ca \\
        -keyout ca.key -out ca.crt
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj /CN=robot.control -keyout robot.control.key \\
        -out robot.control.csr
    openssl x509 -req -in robot.control.csr -CA ca.crt -CAkey ca.key -days 825 -out robot.control.crt \\
        -extfile <(printf "subjectAltName=DNS:localhost,IP:127.0.0.1\\nextendedKeyUsage=serverAuth,clientAuth")

A session uses them with zenoh.certs = DIR and zenoh.identity (the profiles: "{namespace}.{component}" on the robot,
"base"), the router with router.certs and router.identity.
Details: docs/tools.md#certs
"""

log = logging.getLogger("certs")

CA_NAME = "trundle-ca"
BASE_ROLES = ("router", "base")
DEFAULT_DAYS = 825  # the longest validity TLS clients commonly accept for a leaf certificate
BASE_HOSTS = ("localhost", "127.0.0.1")


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _san(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys(hosts):  # in order, once each
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def make_ca(days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(CA_NAME)).issuer_name(_name(CA_NAME))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(role: str, hosts: list[str], ca_key: ec.EllipticCurvePrivateKey, ca: x509.Certificate,
              days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A key and a certificate for `role` (its CN), signed by the CA, for TLS server and client authentication."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_san([*BASE_HOSTS, *hosts]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # also when it existed before with a looser mode


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def write_certs(out: Path, roles: list[str], hosts: list[str], days: int = DEFAULT_DAYS,
                force: bool = False) -> list[Path]:
    """Make the CA and a certificate per role in `out`; the files written. FileExistsError if any is there already
    (unless `force`)."""
    files = [out / "ca.crt", out / "ca.key"] + [out / f"{r}.{ext}" for r in roles for ext in ("crt", "key")]
    there = [str(f) for f in files if f.exists()]
    if there and not force:
        raise FileExistsError(f"{', '.join(there)} already exist; --force replaces them (every role's certificate "
                              "must then be redeployed: the new CA does not sign the old ones)")
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca = make_ca(days)
    _write_key(out / "ca.key", ca_key)
    _write_cert(out / "ca.crt", ca)
    for role in roles:
        key, cert = make_leaf(role, hosts, ca_key, ca, days)
        _write_key(out / f"{role}.key", key)
        _write_cert(out / f"{role}.crt", cert)
    return files


def robot_roles(namespaces: list[str]) -> list[str]:
    """The certificates of robots `namespaces`: one per process, NS.<process>."""
    return [acl.robot_identity(ns, p) for ns in namespaces for p in acl.ROBOT_PROCESSES]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trundle certs", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dir", type=Path, metavar="DIR", help="where to write ca.crt, ca.key, ROLE.crt, ROLE.key")
    parser.add_argument("--robot", action="append", metavar="NS",
                        help="a robot namespace: a certificate for each of its processes, NS.<process> (repeatable; "
                        "default: robot)")
    parser.add_argument("--role", action="append", default=[], metavar="NAME",
                        help="another role to make a certificate for, its CN (repeatable; router and base always)")
    parser.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                        help="a name or address the router is reached at, added to every certificate (repeatable)")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity [days] (default {DEFAULT_DAYS})")
    parser.add_argument("--force", action="store_true", help="replace certificates and keys already in DIR")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    roles = [*BASE_ROLES, *robot_roles(args.robot or ["robot"]), *args.role]
    bad = [r for r in roles if not r or "/" in r or r.startswith(".")]
    if bad or len(set(roles)) != len(roles) or "ca" in roles or args.days <= 0:
        log.error("roles must be distinct plain names other than 'ca' (got %s), and --days > 0", roles)
        return 2
    try:
        files = write_certs(args.dir, roles, args.host, args.days, args.force)
    except (FileExistsError, OSError) as exc:
        log.error("%s", exc)
        return 2
    log.info("wrote %s; keys are 0600; keep ca.key off the robot", ", ".join(str(f) for f in files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
