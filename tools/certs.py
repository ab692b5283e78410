"""A test certificate authority and one certificate per role, for Zenoh's mutual TLS.

For trying a TLS profile and for the tests, not a PKI: `ca.pem` (self-signed) and its key
`ca.key`, and per name `<name>.pem` / `<name>.key`, whose common name is the name (what the
router's access control matches) and whose alternative names are the hosts (what a connecting
session checks against the endpoint it dialled, e.g. 127.0.0.1 for tls/127.0.0.1:7447). ECDSA
P-256, valid for `days`. A CA already in the directory signs the new names, so a driver can be
added later without re-issuing the others. A deployment with its own PKI uses its own files
under the same names.
"""

import datetime
import ipaddress
import os
import re
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import UnsupportedAlgorithm
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from robots.protocol.keys import check_id
from robots.protocol.security import ProfileError

DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_NAME = "skill-cascade test CA"
HOST_NAME = re.compile(r"^(\*\.)?([A-Za-z0-9-]{1,63}\.)*[A-Za-z0-9-]{1,63}\Z")   # after IDNA: labels of a DNS name


def make_certs(out: Path, names, hosts=DEFAULT_HOSTS, days: int = 365) -> list[Path]:
    """Write the CA (unless `out` has one) and a certificate per name; the files written."""
    out = Path(out)
    for name in names:
        check_id(name, "certificate name")
        if name == "ca":
            raise ProfileError("certificate name 'ca': ca.pem and ca.key are the CA's own; name the role")
        for suffix in (".pem", ".key"):
            if (out / f"{name}{suffix}").exists():
                raise ProfileError(f"{out / name}{suffix} exists: remove it to issue a new one")
    if (out / "ca.pem").exists() != (out / "ca.key").exists():
        held, missing = ("ca.pem", "ca.key") if (out / "ca.pem").exists() else ("ca.key", "ca.pem")
        raise ProfileError(f"{out} holds {held} without {missing}: make-certs issues only from a CA whose key it "
                           f"has, and never replaces one; use another --out, or put {missing} beside it")
    hosts = [_host(h) for h in hosts if h.strip()]     # all checked before anything is written
    if not hosts:
        raise ProfileError("--hosts names no host: give the addresses or names the router is reached at")
    out.mkdir(parents=True, exist_ok=True, mode=0o700)      # it holds private keys
    written = []
    if (out / "ca.key").exists():
        ca_key, ca = _existing_ca(out)
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca = _ca_certificate(ca_key, days)
        written += [_write(out / "ca.key", _private(ca_key), secret=True),
                    _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM))]
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        certificate = _leaf(name, key, ca, ca_key, hosts, days)
        written += [_write(out / f"{name}.key", _private(key), secret=True),
                    _write(out / f"{name}.pem", certificate.public_bytes(serialization.Encoding.PEM))]
    return written


def _ca_certificate(key, days: int) -> x509.Certificate:
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    return (_builder(name, name, key.public_key(), days)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))


def _leaf(name: str, key, ca: x509.Certificate, ca_key, hosts, days: int) -> x509.Certificate:
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    return (_builder(subject, ca.subject, key.public_key(), days)
            .add_extension(x509.SubjectAlternativeName(hosts), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            # Each role may listen (the service) or connect (everyone): both usages.
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))


def _builder(subject, issuer, public_key, days: int) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))   # hosts' clocks differ a little
            .not_valid_after(now + datetime.timedelta(days=days)))


def _existing_ca(out: Path):
    """The CA key and certificate an earlier make-certs left in `out`; ProfileError if they are not."""
    try:
        key = serialization.load_pem_private_key((out / "ca.key").read_bytes(), password=None)
        ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    except (OSError, ValueError, TypeError, UnsupportedAlgorithm) as e:
        raise ProfileError(f"{out}: ca.key and ca.pem are not a CA's unencrypted key and certificate in PEM ({e}); "
                           "remove both to make a new CA") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) or key.public_key() != ca.public_key():
        raise ProfileError(f"{out}: ca.key is not the EC key of ca.pem (make-certs writes both); remove both to "
                           "make a new CA")
    return key, ca


def _host(host: str) -> x509.GeneralName:
    host = host.strip()
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    if address is not None and address.is_unspecified:
        raise ProfileError(f"--hosts {host!r}: a listening wildcard, which nobody dials; give the address the "
                           "others connect to")
    if address is not None:
        return x509.IPAddress(address)
    if all(label.isdigit() for label in host.split(".")):
        raise ProfileError(f"--hosts {host!r}: not an IP address (each of its four numbers is at most 255)")
    try:
        name = host.encode("idna").decode("ascii")
    except UnicodeError:
        name = ""
    if HOST_NAME.match(name):
        return x509.DNSName(name)
    raise ProfileError(f"--hosts {host!r}: neither an IP address nor a host name")


def _private(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _write(path: Path, data: bytes, secret: bool = False) -> Path:
    """A new file (never over an old one), a key readable by its owner alone whatever the umask."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if secret else 0o644)
    try:
        os.fchmod(fd, 0o600 if secret else 0o644)
        os.write(fd, data)
    finally:
        os.close(fd)
    return path
