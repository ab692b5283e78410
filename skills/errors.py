"""Typed errors of the learning core.

Every error carries a stable ``code`` so that the service and the command line can turn it
into an exit status or a wire error without parsing the message.
"""


class SkillError(Exception):
    """Base class: something the caller can fix, described in the message."""

    code = "Internal"


class InvalidArgument(SkillError):
    """A value the caller passed is malformed (shape, range, NaN, unknown key)."""

    code = "InvalidArgument"


class DemoError(InvalidArgument):
    """A demonstration file cannot be used; the message names the file and the problem."""

    code = "InvalidDemo"


class ConfigError(InvalidArgument):
    """A training setting is unknown or out of range; the message names the key."""

    code = "InvalidConfig"


class NotFound(SkillError):
    """A skill, version or file that was asked for does not exist."""

    code = "NotFound"


class ArtifactCorrupt(SkillError):
    """A stored skill failed verification: hash mismatch, truncation, unknown schema."""

    code = "ArtifactCorrupt"


class FidelityError(SkillError):
    """A trained policy strays from its demonstration beyond the fidelity tolerance, or never
    reaches its subgoal, and publishing was asked to be strict (skills/fidelity.py)."""

    code = "FidelityExceeded"


class SignatureRefused(ArtifactCorrupt):
    """A stored skill is unsigned, signed by a key that is not trusted, or its signature does
    not verify (skills/signature.py). It keeps ArtifactCorrupt's code: the service refuses it
    as it refuses a tampered artifact (ARTIFACT_CORRUPT) and the command line exits 4."""
