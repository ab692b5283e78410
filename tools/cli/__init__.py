"""`cascade <verb>`: one module per verb, listed explicitly in tools/cli/command.py's VERBS.

The package itself imports nothing: `python -m tools.cli` imports it before tools/entry.py puts
its early Ctrl-C handler in place, and the command line imports numpy and scipy through the error
vocabulary (a Ctrl-C during that second was a traceback). So `main`, `parser` and the rest come
from tools/cli/command.py on first use.
"""

import importlib

_NAMES = ("EXIT_CODES", "VERBS", "main", "parser", "version")

__all__ = list(_NAMES)


def __getattr__(name: str):
    if name not in _NAMES:
        raise AttributeError(f"module 'tools.cli' has no attribute {name!r}")
    return getattr(importlib.import_module("tools.cli.command"), name)
