"""The driver protocol: key expressions (keys), wire messages (messages), Zenoh sessions (session).

A driver, a client and the service need only this package to talk to each other.
"""
