"""The long-running service: skill catalog, the cascade executor, the Zenoh server, MCAP
session logs and replay. Users' programs talk to it with `Client`."""

from service.client import Client, GoalHandle, ServiceError

__all__ = ["Client", "GoalHandle", "ServiceError"]
