"""Real processes and real Zenoh on loopback for the integration tests (see tools/processes.py)."""

from robots.protocol.session import ZenohSettings
from tools.processes import ROOT, free_endpoint, spawn, wait_for

__all__ = ["ROOT", "client_settings", "free_endpoint", "spawn", "wait_for"]


def client_settings(endpoint: str) -> ZenohSettings:
    """A test's own session: connects to `endpoint`, listens nowhere, no scouting."""
    return ZenohSettings(connect=(endpoint,))
