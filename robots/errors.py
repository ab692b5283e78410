"""Typed errors of the robot layer, with the same stable codes as `skills.errors`.

`robots/` must not import `skills/`, so the codes are repeated here rather than shared.
"""


class KinematicsError(ValueError):
    """A joint configuration, twist or orientation passed in is malformed (shape, NaN, Inf)."""

    code = "InvalidArgument"
