"""The fleet's certificate authority and the credentials it issues (`fleet credentials`).

One folder holds everything the coordinator needs, and one small bundle per robot or viewer holds
what that process needs:

    <dir>/ca.pem, ca.key                 the fleet CA (the key never leaves this folder)
    <dir>/coordinator.pem, .key          the router's certificate (names: the hosts it serves)
    <dir>/model-signing.key, .pub        ed25519 key that signs every model manifest
    <dir>/issued/<kind>-<name>/          a bundle: ca.pem, cert.pem, key.pem, model-signing.pub

Each certificate's Common Name is the identity Zenoh's access control matches: a robot's id,
`viewer-<name>`, or `router-<home>` for a home's router. A bundle never holds the CA's key or
the model-signing key: those stay in this folder, on the machine that issues and signs. A
certificate without a Common Name crashes Zenoh's TLS link (upstream issue 2400), so none is ever
issued.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, ed25519
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fleet.protocol.errors import CredentialsError
from fleet.protocol.keys import check_id
from fleet.protocol.session import TlsFiles
from fleet.protocol.signing import ModelSigner
from fleet.security.acl import COORDINATOR_CN, ROUTER_PREFIX, VIEWER_PREFIX

KINDS = ("robot", "viewer", "router", "coordinator")
_PREFIXES = {"robot": "", "viewer": VIEWER_PREFIX, "router": ROUTER_PREFIX}
_VALID = dt.timedelta(days=3650)


@dataclass(frozen=True)
class FleetCA:
    """The credentials folder of a fleet."""

    root: Path

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca.key"

    @property
    def signing_key(self) -> Path:
        return self.root / "model-signing.key"

    @property
    def signing_public(self) -> Path:
        return self.root / "model-signing.pub"

    def coordinator_tls(self) -> TlsFiles:
        return TlsFiles(
            ca=self.ca_cert, cert=self.root / "coordinator.pem", key=self.root / "coordinator.key"
        )

    def bundle(self, kind: str, name: str) -> Path:
        return self.root / "issued" / f"{kind}-{name}"

    def exists(self) -> bool:
        return self.ca_cert.exists() and self.ca_key.exists()

    # -- creating ---------------------------------------------------------------------------
    def init(self, hosts: list[str]) -> None:
        """Create the CA, the coordinator's certificate for `hosts`, and the model-signing key."""
        if self.exists():
            raise CredentialsError(f"{self.root} already holds a fleet CA; refusing to overwrite it")
        self.root.mkdir(mode=0o700, parents=True, exist_ok=True)
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "fleet-ca")])
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + _VALID)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(key, hashes.SHA256())
        )
        _write_key(self.ca_key, key)
        self.ca_cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        signing = ed25519.Ed25519PrivateKey.generate()
        _write_key(self.signing_key, signing)
        self.signing_public.write_bytes(
            signing.public_key().public_bytes(
                serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
            )
        )
        tls = self.coordinator_tls()
        self._issue_to(COORDINATOR_CN, hosts or ["localhost", "127.0.0.1"], tls.cert, tls.key)

    def issue(self, kind: str, name: str, hosts: list[str] | None = None) -> Path:
        """A bundle for robot `name` (CN = the robot id), viewer `name` (CN = viewer-<name>) or the
        router of home `name` (CN = router-<name>; `hosts`: the names robots reach it at)."""
        if kind not in _PREFIXES:
            raise CredentialsError(f"kind must be robot, viewer or router, not {kind!r}")
        if not self.exists():
            raise CredentialsError(f"no fleet CA in {self.root}: run `fleet credentials init` first")
        check_id(name, f"{kind} name")
        if kind == "robot" and (name == COORDINATOR_CN or name.startswith((VIEWER_PREFIX, ROUTER_PREFIX))):
            raise CredentialsError(f"robot id {name!r} would pass for the coordinator, a viewer or a router")
        folder = self.bundle(kind, name)
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        common_name = _PREFIXES[kind] + name
        self._issue_to(common_name, hosts or [], folder / "cert.pem", folder / "key.pem")
        (folder / "ca.pem").write_bytes(self.ca_cert.read_bytes())
        (folder / "model-signing.pub").write_bytes(self.signing_public.read_bytes())
        return folder

    def _issue_to(self, common_name: str, hosts: list[str], cert_path: Path, key_path: Path) -> None:
        if not common_name:
            raise CredentialsError("a certificate needs a Common Name (Zenoh's TLS link fails without one)")
        ca_key = serialization.load_pem_private_key(self.ca_key.read_bytes(), password=None)
        ca_cert = x509.load_pem_x509_certificate(self.ca_cert.read_bytes())
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        builder = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + _VALID)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
        )
        names = [_general_name(h) for h in hosts] or [x509.DNSName(common_name)]
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        _write_key(key_path, key)
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def common_name_of(bundle: Path) -> str:
    """The Common Name of a bundle's certificate: who that process is to access control."""
    cert = x509.load_pem_x509_certificate((Path(bundle) / "cert.pem").read_bytes())
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


def _general_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write_key(path: Path, key: object) -> None:
    """A private key, readable by its owner alone."""
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    # O_CREAT's mode applies only to a new file: a key file issued again keeps a loose mode unless told.
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


@dataclass(frozen=True)
class Security:
    """What the coordinator takes from the credentials folder: its TLS files, signer, viewers."""

    ca: FleetCA
    tls: TlsFiles
    signer: ModelSigner

    @classmethod
    def load(cls, folder: Path) -> Security:
        ca = FleetCA(Path(folder))
        if not ca.exists():
            raise CredentialsError(
                f"no fleet CA in {folder}: run `fleet credentials init --dir {folder}` first"
            )
        return cls(ca=ca, tls=ca.coordinator_tls(), signer=ModelSigner(ca.signing_key))

    def viewers(self) -> list[str]:
        """Names of the viewers credentials were issued to."""
        return self._issued("viewer")

    def routers(self) -> list[str]:
        """Homes whose router credentials were issued."""
        return self._issued("router")

    def _issued(self, kind: str) -> list[str]:
        issued = self.ca.root / "issued"
        return (
            sorted(p.name.removeprefix(f"{kind}-") for p in issued.glob(f"{kind}-*"))
            if issued.exists()
            else []
        )

    @staticmethod
    def check_endpoints(endpoints: list[str]) -> None:
        """With credentials every link is TLS: a plain endpoint would bypass authentication."""
        plain = [e for e in endpoints if not e.startswith("tls/")]
        if plain:
            raise CredentialsError(
                f"with credentials, every endpoint must be tls/...: {', '.join(plain)} is not"
            )
