"""Zenoh security profiles: who may open a session, and what each role may do once it has one.

Without a profile, anyone who reaches the router may invoke and cancel goals, command the
driver, forge the states the service acts on and deactivate the driver. A profile is a
directory written by `cascade security make-profile`: one Zenoh configuration per role
(`<role>.json5`, given to any verb as `--zenoh-config`) and the router's password dictionary
(`passwords`). Every session authenticates as its role (user/password, a random password per
role); the listening router (`cascade serve`, or `cascade router` with `hub=True`) holds the
dictionary and an access control that denies by default and allows each role what the role
table (config/zenoh/roles.yaml) lists. With certificates (`cascade security make-certs`) every
link is TLS with mutual certificates, and a session must also present its role's certificate
(common name = role name).

The files are plain Zenoh configuration with the same scouting (off), connect retry and lease
as a flagless session (robots/protocol/session.py). Secrets are inline, the certificates as
base64, so one file is all a host needs: each is secret (mode 0600).
"""

import base64
import copy
import ipaddress
import json
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from robots.errors import ProtocolError
from robots.protocol.keys import PREFIX, check_id
from robots.protocol.session import _DEFAULTS as SESSION_DEFAULTS
from robots.protocol.session import DEFAULT_ENDPOINT

ROLES_FILE = Path(__file__).resolve().parents[2] / "config" / "zenoh" / "roles.yaml"
PASSWORDS = "passwords"
SERVICE, HUB = "service", "router"    # the service's role; the file of a separate router

# What each list of a role allows across the router: (flow, Zenoh message, list). Ingress is
# what the role's session sends the router, egress what the router sends it.
GRANTS = (
    ("ingress", "put", "publish"),
    ("ingress", "declare_subscriber", "subscribe"),
    ("egress", "put", "subscribe"),
    ("ingress", "query", "query"),
    ("egress", "reply", "query"),
    ("ingress", "declare_queryable", "answer"),
    ("ingress", "reply", "answer"),
    ("egress", "query", "answer"),
    ("ingress", "liveliness_token", "token"),
    ("ingress", "declare_liveliness_subscriber", "watch"),
    ("ingress", "liveliness_query", "watch"),
    ("egress", "liveliness_token", "watch"),
)
# Every role is told where subscribers and queryables are: a client sends a put only where it
# knows of a subscriber (measured: a driver told of no subscriber published nothing), and a
# subscription such as the session log's `cascade/v1/panda0/**` is not inside any one topic.
DISCOVERY = {"id": "discovery", "messages": ["declare_subscriber", "declare_queryable"], "flows": ["egress"],
             "permission": "allow", "key_exprs": [f"{PREFIX}/**"]}


ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):[0-9]{1,5}\Z")


class ProfileError(ProtocolError):
    """A role table, certificate or profile directory is missing or malformed, or would be
    overwritten; the message names the file and what to do."""

    code = "InvalidConfig"


class Role(msgspec.Struct, forbid_unknown_fields=True):
    """What one role may do: key expressions relative to `cascade/v1/` per list (see GRANTS)."""

    publish: list[str] = []
    subscribe: list[str] = []
    query: list[str] = []
    answer: list[str] = []
    token: list[str] = []
    watch: list[str] = []


def load_roles(path: Path = ROLES_FILE) -> dict[str, Role]:
    """The role table; ProfileError naming the file and the role or key that is wrong."""
    from skills.config import read_mapping    # the project's strict YAML: a role or key given twice is refused

    path = Path(path)
    if not path.exists():
        raise ProfileError(f"{path}: no such file; pass --roles FILE (the shipped one is {ROLES_FILE})")
    expected = "a mapping of role name -> what it may do"
    raw = read_mapping(path, ProfileError, "role table", expected)
    if not raw:
        raise ProfileError(f"{path}: expected {expected}")
    roles = {}
    for name, entry in raw.items():
        try:
            check_id(name, "role name")
            roles[name] = msgspec.convert(entry or {}, Role)
        except (ProtocolError, msgspec.ValidationError) as e:
            raise ProfileError(f"{path}: role {name!r}: {e}") from None
        for field in Role.__struct_fields__:
            for pattern in getattr(roles[name], field):
                try:
                    zenoh.KeyExpr(f"{PREFIX}/{pattern}")
                except zenoh.ZError:
                    raise ProfileError(f"{path}: role {name!r}: {field}: {pattern!r} is not a key "
                                       f"expression relative to {PREFIX}/ (e.g. '*/state')") from None
    return roles


def access_control(roles: dict[str, Role], tls: bool) -> dict:
    """Zenoh's `access_control` for the router: deny by default, allow each role its lists.

    A role's subject is its user name and, with TLS, also its certificate's common name: a
    session matches only if it presents both."""
    rules, policies = [DISCOVERY], []
    for name, role in roles.items():
        ids = [DISCOVERY["id"]]
        for flow, message, field in GRANTS:
            patterns = getattr(role, field)
            if patterns:
                ids.append(f"{name} {field}: {flow} {message}")
                rules.append({"id": ids[-1], "messages": [message], "flows": [flow], "permission": "allow",
                              "key_exprs": [f"{PREFIX}/{p}" for p in patterns]})
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    subjects = [{"id": name, "usernames": [name], **({"cert_common_names": [name]} if tls else {})}
                for name in roles]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class Profile:
    """What `make-profile` writes: `listen` is where the listening router listens, `connect`
    where every other role connects (by default the same endpoint); `certs` is a directory of
    `make-certs` (TLS on); `hub` makes the listener a separate `cascade router`."""

    roles: dict
    listen: str = DEFAULT_ENDPOINT
    connect: str | None = None
    certs: Path | None = None
    hub: bool = False

    def __post_init__(self):
        for flag, endpoint in (("--listen", self.listen), ("--connect", self.connect)):
            if endpoint is not None and not ENDPOINT.match(endpoint):
                raise ProfileError(f"{flag} {endpoint!r}: an endpoint is <tcp|tls|udp|quic>/<host>:<port>, e.g. "
                                   f"{DEFAULT_ENDPOINT}")
        for flag, endpoint in (("--listen", self.listen), ("--connect", self.connect)):
            if endpoint is None:
                continue
            port = int(endpoint.rsplit(":", 1)[1]) if endpoint.rsplit(":", 1)[1].isdigit() else -1
            if not 1 <= port <= 65535:
                raise ProfileError(f"{flag} {endpoint!r}: the port must be 1 to 65535")
            tls = endpoint.startswith("tls/")
            if (self.certs is not None and not tls) or (self.certs is None and (tls or endpoint.startswith("quic/"))):
                raise ProfileError(f"{flag} {endpoint}: a TLS profile (--certs) listens and connects on "
                                   "tls/<host>:<port>, and only a TLS profile does (quic needs certificates too)")
        if self.hub and HUB in self.roles:
            raise ProfileError(f"--hub: the role table has a role named {HUB!r}, the name of the hub's own file")
        host = self.listen.split("/", 1)[-1].rsplit(":", 1)[0]
        if not self.connect and host in ("0.0.0.0", "[::]"):
            raise ProfileError(f"--listen {self.listen} names no host to connect to: give --connect "
                               "<proto>/<the listener's host>:<port>")

    @property
    def connect_to(self) -> str:
        return self.connect or self.listen

    @property
    def listener(self) -> str:
        return HUB if self.hub else SERVICE


def _session(mode: str, listen: list, connect: list) -> dict:
    config = {"mode": mode, "listen": {"endpoints": listen}, **copy.deepcopy(SESSION_DEFAULTS)}
    config["connect"]["endpoints"] = connect
    return config


def _tls(certs: Path, name: str, side: str) -> dict:
    """The TLS section for `name` on the `listen` or `connect` side, its files inline."""
    def inline(filename: str) -> str:
        path = certs / filename
        try:
            return base64.b64encode(path.read_bytes()).decode()
        except OSError as e:
            raise ProfileError(f"{path}: {e.strerror}; `cascade security make-certs --out {certs} "
                               f"--names {name}` makes it") from None

    return {"enable_mtls": True, "root_ca_certificate_base64": inline("ca.pem"),
            f"{side}_certificate_base64": inline(f"{name}.pem"), f"{side}_private_key_base64": inline(f"{name}.key")}


def listener_config(profile: Profile, passwords: Path) -> dict:
    """The listening router: it checks every password and certificate, and enforces the roles."""
    config = _session("router", [profile.listen], [])
    config["transport"]["auth"] = {"usrpwd": {"dictionary_file": str(passwords.resolve())}}
    config["access_control"] = access_control(profile.roles, tls=profile.certs is not None)
    if profile.certs:
        config["transport"]["link"].update(protocols=["tls"], tls=_tls(profile.certs, profile.listener, "listen"))
    return config


def connector_config(profile: Profile, role: str, password: str) -> dict:
    """A role's session: its credentials, connecting to the listener. The service is a router
    (the hub of its drivers and clients) also when it connects to a separate one."""
    config = _session("router" if role == SERVICE else "client", [], [profile.connect_to])
    config["transport"]["auth"] = {"usrpwd": {"user": role, "password": password}}
    if profile.certs:
        config["transport"]["link"].update(protocols=["tls"], tls=_tls(profile.certs, role, "connect"))
    return config


def write_profile(profile: Profile, out: Path) -> list[Path]:
    """Write the profile into `out` (new or empty); the files written, the listener's first."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ProfileError(f"{out} is not empty: a new profile's passwords would not match the files "
                           "already handed out; choose another --out or remove it")
    passwords = {role: secrets.token_urlsafe(24) for role in profile.roles}
    dictionary = out / PASSWORDS
    configs = {profile.listener: listener_config(profile, dictionary)}     # built first: a missing
    for role, password in passwords.items():                              # certificate writes nothing
        if role != profile.listener:
            configs[role] = connector_config(profile, role, password)
    if profile.certs:
        check_hosts(profile)
    out.mkdir(parents=True, exist_ok=True)
    _write_secret(dictionary, "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    written = [_write_secret(out / f"{name}.json5", _json5(name, config)) for name, config in configs.items()]
    return written + [dictionary]


def _valid_for(host: str, dns: list[str], ips: list) -> bool:
    """Whether a certificate naming `dns` and `ips` is valid for `host`, as a TLS client judges it:
    names without regard to case, a leftmost `*.` label for one label, addresses by value."""
    try:
        return ipaddress.ip_address(host) in ips
    except ValueError:
        pass
    host = host.lower().rstrip(".")
    for name in (n.lower().rstrip(".") for n in dns):
        if name == host or (name.startswith("*.") and "." in host and host.split(".", 1)[1] == name[2:]):
            return True
    return False


def check_hosts(profile: Profile) -> None:
    """The host the roles dial must be one the listener's certificate names, or every TLS
    handshake fails and each role reports only that nothing answered."""
    from cryptography import x509

    host = profile.connect_to.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    path = profile.certs / f"{profile.listener}.pem"
    try:
        names = x509.load_pem_x509_certificate(path.read_bytes()).extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value
    except (ValueError, x509.ExtensionNotFound) as e:
        raise ProfileError(f"{path}: not a certificate with the hosts it is valid for ({e})") from None
    dns, ips = names.get_values_for_type(x509.DNSName), names.get_values_for_type(x509.IPAddress)
    valid = [*dns, *map(str, ips)]
    if not _valid_for(host, dns, ips):
        raise ProfileError(f"{profile.connect_to}: the roles would dial {host}, which {path.name} is not valid for "
                           f"(its hosts: {', '.join(valid)}); make the certificates with --hosts {host},... "
                           "or connect to one of those")


def _json5(name: str, config: dict) -> str:
    header = (f"// The Zenoh configuration of `{name}`, from `cascade security make-profile`.\n"
              "// Secret: it holds credentials (with TLS a private key). Use it as --zenoh-config.\n")
    return header + json.dumps(config, indent=2) + "\n"


def _write_secret(path: Path, text: str) -> Path:
    path.touch(mode=0o600)
    path.write_text(text)
    return path
