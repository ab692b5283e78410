"""cascade protocol schemas --out DIR: the JSON Schema of every wire message, one file each
(`cascade.InvokeRequest.json`, ...), for clients written without this project's Python
(docs/protocol.md). Each is the schema record a session log has for that message; a type's
schema name is also the one its Zenoh encoding names (`application/json;<name>`)."""

import json
from pathlib import Path

from robots.protocol import messages as m
from skills.files import check_writable, write_whole


def add_arguments(p):
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION",
                               help="`cascade protocol ACTION --help` for its arguments")
    schemas = actions.add_parser("schemas", help="write the JSON Schema of every message into a folder")
    schemas.add_argument("--out", type=Path, required=True, help="folder for <schema name>.json files")


def run(args) -> int:
    check_writable(args.out, folder=True)
    args.out.mkdir(parents=True, exist_ok=True)
    for cls, name in m.SCHEMAS.items():
        write_whole(args.out / f"{name}.json", json.dumps(json.loads(m.json_schema(cls)), indent=2) + "\n")
    print(f"{len(m.SCHEMAS)} schemas -> {args.out}: {', '.join(sorted(m.SCHEMAS.values()))}")
    return 0
