"""cascade security make-certs --out DIR [--names A,B] [--hosts H1,H2] | make-profile --out DIR
[--certs DIR] [--listen EP] [--connect EP] [--hub] [--roles FILE]

Security profiles for the Zenoh sessions (docs/security.md): `make-profile` writes one Zenoh
configuration per role to pass as `--zenoh-config`; `make-certs` a test CA and certificates for
a TLS profile.
"""

from pathlib import Path

from robots.protocol.security import HUB, ROLES_FILE, Profile, ProfileError, load_roles, write_profile
from robots.protocol.session import DEFAULT_ENDPOINT


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def add_arguments(p):
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION",
                              help="make-certs: a test CA and per-role certificates; make-profile: per-role Zenoh configs")
    certs = actions.add_parser("make-certs", help="a test CA and a certificate per role (common name = role)")
    certs.add_argument("--out", type=Path, required=True, help="directory (an existing CA in it signs the new names)")
    certs.add_argument("--names", type=_names, help="comma-separated roles (default: the role table's "
                       f"roles and {HUB}, the listener of a --hub profile)")
    certs.add_argument("--hosts", type=_names, default=["localhost", "127.0.0.1"],
                       help="comma-separated host names or addresses the certificates are valid for, "
                            "i.e. where the listener is dialled (default localhost,127.0.0.1)")
    certs.add_argument("--roles", type=Path, default=ROLES_FILE, help=f"role table (default {ROLES_FILE})")
    profile = actions.add_parser("make-profile", help="one Zenoh configuration per role: credentials, "
                                 "access control, TLS with --certs")
    profile.add_argument("--out", type=Path, required=True, help="a new or empty directory")
    profile.add_argument("--roles", type=Path, default=ROLES_FILE, help=f"role table (default {ROLES_FILE})")
    profile.add_argument("--certs", type=Path, help="a make-certs directory: TLS with mutual certificates")
    profile.add_argument("--listen", help=f"where the listener listens (default {DEFAULT_ENDPOINT}, "
                         "tls/127.0.0.1:7447 with --certs)")
    profile.add_argument("--connect", help="where the other roles connect (default: the --listen endpoint)")
    profile.add_argument("--hub", action="store_true",
                         help=f"the listener is a separate `cascade router` ({HUB}.json5); the service connects to it")


def run(args) -> int:
    return ACTIONS[args.action](args)


def _make_certs(args) -> int:
    from tools.certs import make_certs   # importing cryptography takes ~0.1 s: only this action needs it

    names = args.names if args.names is not None else list(load_roles(args.roles)) + [HUB]
    if not names:
        raise ProfileError("--names names no role: give comma-separated role names, or leave it out for all")
    for path in make_certs(args.out, names, args.hosts):
        print(path)
    return 0


def _make_profile(args) -> int:
    default = DEFAULT_ENDPOINT.replace("tcp/", "tls/") if args.certs else DEFAULT_ENDPOINT
    profile = Profile(load_roles(args.roles), args.listen or default, args.connect, args.certs, args.hub)
    written = write_profile(profile, args.out)
    for path in written:
        print(path)
    listener = written[0]
    print(f"start the listener with --zenoh-config {listener} and every other process with its "
          f"role's file; copy a role's file to its host only (each holds that role's secrets)")
    return 0


ACTIONS = {"make-certs": _make_certs, "make-profile": _make_profile}
