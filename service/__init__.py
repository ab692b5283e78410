"""The long-running service: skill store access, the cascade executor, the Zenoh server,
MCAP session recording and replay. Filled in by the executor and service issues."""
