"""Training settings: one dataclass, loadable from YAML, overridable by flags, validated."""

import re
import reprlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import msgspec
import yaml

from skills.errors import ConfigError

METHODS = {
    # name: (segmented, stable, tube). The paper trains on the demonstration only; the tube of
    # off-demo points (train._tube) is this project's addition. "-paper" names train without it,
    # so the table can say what the Lyapunov projection and the tube each buy.
    "ours": (True, True, True),
    "bc-seg": (True, False, True),
    "ours-paper": (True, True, False),
    "bc-seg-paper": (True, False, False),
    "snds": (False, True, True),
    "bc": (False, False, True),
}


@dataclass(frozen=True)
class TrainConfig:
    method: str = "ours"
    epochs: int = 10_000
    eta: float = 0.01            # AWE tolerance (m)
    gamma: float = 0.5           # hybrid loss: weight of the velocity term, 1 - gamma on rollouts
    horizon: int = 4             # forward-Euler steps per rollout in the hybrid loss
    samples: int = 32            # training points per segment, resampled from its waypoint polyline
    tube_samples: int = 48       # extra points beside the demo, pulled back onto it (train._tube)
    tube_radius: float = 0.12    # m, how far beside the demo they lie at most (a shove is 10 cm)
    tube_gain: float = 8.0       # per segment duration: how fast the flow there returns to the demo
    tube_lookback: float = 1.0   # rejoin the demo this many deviations upstream (arc length; 0: nearest)
    hidden: int = 32             # units in the Lyapunov network and in the nominal MLP
    alpha: float = 1.0           # dV/dt <= -alpha V, per segment duration (normalised time)
    lyapunov_eps: float = 0.05   # eps |z|^2 <= V <= (1/2 + eps) |z|^2
    demo_decrease_weight: float = 3.0  # the demo-consistency term on V (train._DemoDecrease); 0: off
    demo_decrease_rate: float = 2.0    # ... asks the demo to decrease V this many times alpha's rate
    lr: float = 0.01             # Adam, cosine-decayed to lr_final
    lr_final: float = 1e-4
    grad_clip: float = 10.0      # per-policy gradient norm
    seed: int = 0
    restarts: int = 1            # initialisations per policy, trained in the same batch
    select_snapshots: int = 20   # evenly spaced snapshots per restart compared by demo tracking
    select_slack: float = 0.003  # m: the lowest-loss snapshot within this of the best tracking
    min_hold: int = 3            # a gripper toggle must hold this many frames to be a subgoal
    loop_margin: float = 0.003   # m: a segment that loops deeper than this is split (skills/loops.py); 0: never
    switch_radius: float = 0.008  # epsilon_k: distance at which the executor switches (m)
    min_length: float = 0.01     # floor of the normalising length scale (m)
    certificate_points: int = 10_000
    certificate_starts: int = 100
    fidelity_tolerance: float = 0.02  # m: a segment whose rollout strays farther from the demo is flagged
    fidelity_splits: int = 2     # ... and split where it strayed most, then trained again, at most this often (ours)

    def __post_init__(self):
        _validate(self)

    @property
    def segmented(self) -> bool:
        return METHODS[self.method][0]

    @property
    def stable(self) -> bool:
        return METHODS[self.method][1]

    @property
    def tube(self) -> int:
        """Tube points per policy: tube_samples for a method that uses the tube, else 0."""
        return self.tube_samples if METHODS[self.method][2] else 0

    def to_dict(self) -> dict:
        return asdict(self)


MAX_COUNT = 10_000_000      # epochs, units, samples, a seed: beyond it a typo, not a setting
# Per policy, in values of the training's and the certificate's arrays (each several such, as
# float32): 1,000,000 samples x 32 units ran out of memory; the defaults are 2,560 and 320,000,
# the largest tried on LASA 589,824 (BENCHMARKS.md, the capacity row).
MAX_TRAINING_SIZE = 10_000_000
MAX_CERTIFICATE_SIZE = 100_000_000
_POSITIVE_INT = ("epochs", "restarts", "select_snapshots", "horizon", "hidden", "min_hold",
                 "certificate_points", "certificate_starts")
_POSITIVE = ("eta", "select_slack", "tube_radius", "tube_gain", "alpha", "lyapunov_eps", "lr", "lr_final",
             "grad_clip", "switch_radius", "min_length", "fidelity_tolerance")
_NON_NEGATIVE = ("tube_lookback", "loop_margin", "demo_decrease_weight", "demo_decrease_rate")


def _validate(c: TrainConfig) -> None:
    if c.method not in METHODS:
        raise ConfigError(f"method: unknown method {c.method!r}; choose one of {sorted(METHODS)}")
    for name in _POSITIVE_INT:
        v = getattr(c, name)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_COUNT:
            raise ConfigError(f"{name}: must be an integer from 1 to {MAX_COUNT:,}, got {v!r}")
    if isinstance(c.samples, bool) or not isinstance(c.samples, int) or not 4 <= c.samples <= MAX_COUNT:
        raise ConfigError(f"samples: must be an integer from 4 to {MAX_COUNT:,}, got {c.samples!r}")
    for name in ("seed", "tube_samples", "fidelity_splits"):
        v = getattr(c, name)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_COUNT:
            raise ConfigError(f"{name}: must be an integer from 0 to {MAX_COUNT:,}, got {v!r}")
    for name in _POSITIVE + _NON_NEGATIVE:
        v, zero_ok = getattr(c, name), name in _NON_NEGATIVE
        number = not isinstance(v, bool) and isinstance(v, (int, float)) and 0 <= v < float("inf")
        if not number or (v == 0 and not zero_ok):
            kind = "non-negative" if zero_ok else "positive"
            raise ConfigError(f"{name}: must be a {kind} finite number, got {v!r}")
    if isinstance(c.gamma, bool) or not isinstance(c.gamma, (int, float)) or not 0.0 <= c.gamma <= 1.0:
        raise ConfigError(f"gamma: must be a number in [0, 1], got {c.gamma!r}")
    if c.lr_final > c.lr:      # "decayed" to a larger rate: it would rise through the training
        raise ConfigError(f"lr_final {c.lr_final} is above lr {c.lr}; the rate decays from lr to lr_final")
    if c.certificate_starts < 100 or c.certificate_points < 10_000:
        raise ConfigError("certificate_points must be >= 10000 and certificate_starts >= 100")
    size = (c.samples + c.tube_samples) * c.hidden * c.restarts
    if size > MAX_TRAINING_SIZE or c.certificate_points * c.hidden > MAX_CERTIFICATE_SIZE:
        raise ConfigError(f"(samples + tube_samples) x hidden x restarts is {size:,} and certificate_points x hidden "
                          f"{c.certificate_points * c.hidden:,}: at most {MAX_TRAINING_SIZE:,} and "
                          f"{MAX_CERTIFICATE_SIZE:,}, as the training's arrays grow with them")


def config_from_mapping(values: dict, base: TrainConfig | None = None, where: str = "settings") -> TrainConfig:
    """A TrainConfig from `base` (defaults) with `values` applied; unknown keys are errors."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping of setting: value, got {type(values).__name__}")
    known = {f.name: f.type for f in fields(TrainConfig)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{where}: unknown setting {key!r}; known settings: {', '.join(known)}")
    # Validated by msgspec, as every other config of the project is (service.yaml, sim.yaml):
    # types first ("Expected `int`, got `str` - at `$.epochs`"), then the ranges in __post_init__.
    try:
        return msgspec.convert({**asdict(base or TrainConfig()), **values}, TrainConfig)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{where}: {key_named(str(e), values)}") from None
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2's floats (PyYAML follows YAML 1.1, which reads `1e-3` and
    `1.5e2`, an exponent without a dot or a sign, as strings) and no key given twice (which
    would silently keep the last: `max_speed: 0.1` then `max_speed: 0.9`)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (str, int, float, bool)):     # others: the base class says what is wrong
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"the key {key!r} is given twice",
                                                            key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?([0-9][0-9_]*(\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"), list("-+0123456789."))


def read_yaml(path, error=ConfigError, what: str = "config file"):
    """A YAML file's content; `error` (a typed error class) names the file when it is missing,
    cannot be read or is not YAML."""
    path = Path(path)
    if path.exists() and not path.is_file() and not path.is_dir():     # /dev/zero or a pipe: read for ever
        raise error(f"{path}: the {what} is not a regular file")
    try:
        return yaml.load(path.read_text(), Loader=_Loader)
    except FileNotFoundError:
        raise error(f"{path}: {what} does not exist") from None
    except OSError as e:
        raise error(f"{path}: cannot read the {what}: {e.strerror or e}") from None
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as e:    # RecursionError: nested too deep
        raise error(f"{path}: not valid YAML: {e}") from None


def read_mapping(path, error=ConfigError, what: str = "config file",
                 expected: str = "a mapping of settings") -> dict:
    """A YAML file whose top level is a mapping (an empty file: no settings), as every settings
    file of the project is (train, service, sim, teaching scripts); read_yaml's errors, and
    `error` saying what was `expected` when the file holds something else."""
    values = read_yaml(path, error, what)
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise error(f"{path}: expected {expected}, got {type(values).__name__}")
    return values


def load_settings(path) -> dict:
    """The settings of a YAML file (a mapping at top level), validated as a TrainConfig."""
    values = read_mapping(path)
    config_from_mapping(values, where=str(path))
    return values


def load_config(path) -> TrainConfig:
    """Read a YAML file of settings (a mapping at top level)."""
    return config_from_mapping(load_settings(path), where=str(path))


def struct_settings(cls, values, where: str):
    """`values` (a YAML file's mapping, flags merged in) as the msgspec Struct `cls`; ConfigError
    naming `where` and the key that is wrong."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping of settings, got {type(values).__name__}")
    try:
        return msgspec.convert(values, cls)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{where}: {key_named(str(e), values)}") from None


def merge(values: dict, overrides: dict) -> dict:
    """`values` with `overrides` ({"limits.max_speed": 0.2, ...}; None = not given) applied."""
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in values.items()}
    for dotted, value in overrides.items():
        if value is None:
            continue
        head, _, tail = dotted.partition(".")
        if tail:
            section = merged.setdefault(head, {})
            if not isinstance(section, dict):
                raise ConfigError(f"{head}: expected a mapping, got {section!r}")
            section[tail] = value
        else:
            merged[head] = value
    return merged


def key_named(message: str, values=None) -> str:
    """msgspec says "Expected `float` > 0.0 - at `$.limits.max_speed`": lead with the key, and
    say what was given (`values`, the mapping converted) where msgspec does not."""
    text, sep, where = message.rpartition(" - at `$.")
    if not sep:
        return message
    key = where.rstrip("`")
    given = _at(values, key)
    # a wrong value's own words; an unknown or missing field is the mapping's, said already
    if text.startswith("Expected") and given is not _MISSING and ", got " not in text:
        text += f", got {reprlib.repr(given)}"
    return f"{key}: {text}"


_MISSING = object()


def _at(values, key: str):
    """The value at msgspec's path `a.b[0]` in `values`, or _MISSING."""
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", key):
        try:
            values = values[int(part[1:-1])] if part.startswith("[") else values[part]
        except (KeyError, IndexError, TypeError, ValueError):
            return _MISSING
    return values
