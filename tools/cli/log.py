"""cascade log info FILE | export FILE --topic T [--csv | --jsonl] [--out OUT] | recover FILE [--out OUT] [--force]."""

import sys
from datetime import datetime
from pathlib import Path

from service import logfile
from skills.files import check_new_file


def add_arguments(p):
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION",
                               help="`cascade log ACTION --help` for its arguments")
    info = actions.add_parser("info", help="topics, counts, duration, goals and their outcomes")
    info.add_argument("file", type=Path, help="a session log (.mcap), finished or not")
    export = actions.add_parser("export", help="one topic's messages as CSV (default) or JSON lines")
    export.add_argument("file", type=Path, help="a session log (.mcap), finished or not")
    export.add_argument("--topic", required=True, help="the full topic, e.g. cascade/v1/panda0/state "
                        "(`cascade log info FILE` lists them)")
    fmt = export.add_mutually_exclusive_group()
    fmt.add_argument("--csv", dest="format", action="store_const", const="csv",
                     help="CSV (the default): log_time, publish_time (ns), then the payload's fields, "
                          "nested keys joined with '.'")
    fmt.add_argument("--jsonl", dest="format", action="store_const", const="jsonl",
                     help='JSON lines: one {"log_time", "publish_time", "message"} object per message, '
                          "the payload as recorded")
    export.set_defaults(format="csv")
    export.add_argument("--out", type=Path, help="output file, written whole or not at all, its folder created "
                        "(default: stdout)")
    export.add_argument("--force", action="store_true", help="overwrite --out if it exists (default: refuse)")
    recover = actions.add_parser("recover", help="rebuild a valid, indexed file from a log whose "
                                 "writer was killed")
    recover.add_argument("file", type=Path, help="the log its writer did not finish")
    recover.add_argument("--out", type=Path, help="output file, its folder created (default: FILE with "
                         ".recovered.mcap); an existing one is kept unless --force")
    recover.add_argument("--force", action="store_true", help="overwrite --out if it exists (never FILE itself)")


def run(args) -> int:
    return ACTIONS[args.action](args)


def _info(args) -> int:
    print(render_info(logfile.info(args.file)))
    return 0


def render_info(log: logfile.LogInfo) -> str:
    lines = [f"{log.path}"]
    if log.complete:
        lines.append(f"complete, but damaged: {log.damage}" if log.damage else "complete")
    elif log.being_written:
        lines.append(f"BEING WRITTEN ({logfile.BEING_WRITTEN}); counts are what it holds so far")
    else:
        lines.append(f"INCOMPLETE (no summary that reads: {log.damage}); counts are what was "
                     f"salvaged; `cascade log recover {log.path}` writes a valid copy")
    if log.dropped:
        lines.append(f"GAPS: the service dropped {log.dropped} records (its log writer was behind); a goal's "
                     "last status may be among them, and `replay --rerun` compares decisions up to the first gap")
    if log.messages:
        lines.append(f"{log.messages} messages over {log.duration_s:.3f} s, "
                     f"{_clock(log.start_ns)} to {_clock(log.end_ns)}")
    else:
        lines.append("no messages")
    for name, data in log.metadata_records:
        lines.append(f"{name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    if log.attachments:
        lines.append(f"{log.attachments} attachments (e.g. the driver's URDF)")
    if log.topics:
        lines.append("")
        lines.append(f"{'messages':>9}  {'schema':<28} topic")
        lines += [f"{t.messages:>9}  {t.schema_name or '-':<28} {t.topic}" for t in log.topics]
    lines.append("")
    if not log.goals:
        lines.append("no goals")
    for g in log.goals:
        lines.append(f"goal {g.goal_id} on {g.robot}: {g.skill} v{g.version} {g.outcome(log.being_written)} "
                     f"({(g.last_ns - g.first_ns) / 1e9:.3f} s)")
    return "\n".join(lines)


def _clock(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _export(args) -> int:
    note = logfile.reading_note(args.file)
    if note:
        print(note, file=sys.stderr)
    if args.out is None:
        logfile.export(args.file, args.topic, sys.stdout, args.format)
    else:
        check_new_file(args.out, args.force, reading=(args.file,))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        rows = logfile.export(args.file, args.topic, args.out, args.format)
        print(f"{rows} {'rows' if args.format == 'csv' else 'lines'} of {args.topic} -> {args.out}")
    return 0


def _recover(args) -> int:
    out = args.out or args.file.with_suffix(".recovered.mcap")
    check_new_file(out, args.force, reading=(args.file,))
    before = logfile.info(args.file)
    out.parent.mkdir(parents=True, exist_ok=True)
    count = logfile.recover(args.file, out)
    if before.damage:
        note = f" (of what could be read: {before.damage})"
    else:
        note = " (the file was already complete)" if before.complete else ""
    print(f"recovered {count} messages{note} -> {out}")
    return 0


ACTIONS = {"info": _info, "export": _export, "recover": _recover}
