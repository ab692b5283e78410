import pytest

from skills import ConfigError, TrainConfig, load_config
from skills.config import config_from_mapping


def test_yaml_settings_are_applied_and_flags_override(tmp_path):
    f = tmp_path / "train.yaml"
    f.write_text("epochs: 123\ngamma: 0.25\nmethod: bc-seg\n")
    cfg = load_config(f)
    assert (cfg.epochs, cfg.gamma, cfg.method) == (123, 0.25, "bc-seg")
    assert config_from_mapping({"epochs": 7}, cfg).epochs == 7
    assert not cfg.stable and cfg.segmented


@pytest.mark.parametrize("text, key", [
    ("epoch: 5\n", "epoch"),
    ("gamma: 1.5\n", "gamma"),
    ("method: magic\n", "method"),
    ("eta: -1\n", "eta"),
    ("epochs: ten\n", "epochs"),
    ("tube_lookback: -0.5\n", "tube_lookback"),
    ("epochs: 1000000000000000000000\n", "epochs"),
    ("hidden: 100000000000000\n", "hidden"),
    ("seed: -1\n", "seed"),
])
def test_bad_settings_name_the_key(tmp_path, text, key):
    f = tmp_path / "train.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=key):
        load_config(f)


def test_not_a_mapping_and_bad_yaml(tmp_path):
    f = tmp_path / "train.yaml"
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(f)
    f.write_text("epochs: [1\n")
    with pytest.raises(ConfigError, match="YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")


def test_a_settings_file_that_is_no_regular_file_is_refused_not_read_for_ever():
    with pytest.raises(ConfigError, match="not a regular file"):
        load_config("/dev/zero")


def test_an_exponent_without_a_dot_is_a_number_as_in_yaml_1_2(tmp_path):
    f = tmp_path / "train.yaml"
    f.write_text("alpha: 1e-3\ntube_gain: 2E+1\ngamma: 0.5\nmethod: 1e3x\n")
    with pytest.raises(ConfigError, match="method"):     # not a number: still a string
        load_config(f)
    f.write_text("alpha: 1e-3\ntube_gain: 2E+1\nepochs: 1_000\n")
    cfg = load_config(f)
    assert (cfg.alpha, cfg.tube_gain, cfg.epochs) == (0.001, 20.0, 1000)
    f.write_text("epochs: 1e4\n")
    with pytest.raises(ConfigError, match="epochs"):     # a float where a count goes: refused, not cut
        load_config(f)


def test_a_dotted_exponent_is_a_number_and_a_key_given_twice_is_refused(tmp_path):
    f = tmp_path / "train.yaml"
    f.write_text("alpha: 1.5e0\ntube_gain: .5e1\n")
    assert (load_config(f).alpha, load_config(f).tube_gain) == (1.5, 5.0)
    f.write_text("alpha: 0.5\nepochs: 100\nalpha: 0.9\n")       # silently 0.9 before
    with pytest.raises(ConfigError, match="the key 'alpha' is given twice"):
        load_config(f)


def test_integers_are_accepted_for_float_settings():
    assert config_from_mapping({"gamma": 1}).gamma == 1.0
    assert TrainConfig().to_dict()["epochs"] == 10_000


def _loaders():
    """Every settings file the project reads, by the reader of each (skills.config.read_mapping)."""
    from service.config import load as load_service
    from tools.cli import parser
    from tools.cli.sim import settings
    from tools.teach import load_script

    return {"train": load_config, "service": load_service, "teach": load_script,
            "sim": lambda path: settings(parser().parse_args(["sim", "--robot", "p", "--config", str(path)]))}


@pytest.mark.parametrize("kind", ["train", "service", "teach", "sim"])
@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    (b"epochs: [1\n", "not valid YAML"),
    (b"\xff\xfe\x00binary", "not valid YAML"),
    (b"- 1\n- 2\n", "expected a mapping"),
    (b"[" * 20_000 + b"]" * 20_000, "not valid YAML"),
    ("directory", "cannot read"),
])
def test_every_settings_file_fails_alike_with_a_typed_error_naming_it(tmp_path, kind, content, message):
    f = tmp_path / f"{kind}.yaml"
    if content == "directory":
        f.mkdir()
    elif content is not None:
        f.write_bytes(content)
    with pytest.raises(ConfigError, match=message) as caught:
        _loaders()[kind](f)
    assert str(f) in str(caught.value)


@pytest.mark.parametrize("text, key", [
    ("limits: {state_timeout_s: .inf}\n", "state_timeout_s"),          # the watchdog of a silent driver, off
    ("limits: {segment_timeout_factor: .inf}\n", "segment_timeout_factor"),
    ("limits: {workspace: {low: [-1.0e308, -1, 0], high: [1.0e308, 1, 1]}}\n", "workspace"),
    ('log: {dir: "a\\0b"}\n', "log.dir"),                                 # killed the log writer thread
    ("log: {queue: 18446744073709551616}\n", "log.queue"),
    ('store: "s\\0"\n', "store"),
])
def test_service_settings_that_would_disable_a_safeguard_are_refused(tmp_path, text, key):
    from service.config import from_mapping, load

    f = tmp_path / "service.yaml"
    f.write_text("robots: [panda0]\n" + text)
    with pytest.raises(ConfigError, match=key):
        from_mapping(load(f))


def test_a_final_learning_rate_above_the_first_is_refused():
    with pytest.raises(ConfigError, match="lr_final 0.1 is above lr 0.01"):
        config_from_mapping(dict(lr_final=0.1))


@pytest.mark.parametrize("values", [dict(samples=1_000_000), dict(hidden=10_000, certificate_points=100_000),
                                    dict(samples=1000, tube_samples=1000, hidden=1000, restarts=10)])
def test_settings_whose_arrays_would_not_fit_are_refused_before_training(values):
    # samples 1,000,000 used to end in a MemoryError traceback minutes in
    with pytest.raises(ConfigError, match="as the training's arrays grow with them"):
        config_from_mapping(values)


def test_a_setting_out_of_range_is_named_with_the_value_given(tmp_path):
    from service.config import from_mapping, load

    f = tmp_path / "service.yaml"
    f.write_text("robots: [panda0]\nlimits: {max_speed: .nan}\n")
    with pytest.raises(ConfigError, match=r"limits.max_speed: Expected `float` > 0.0, got nan$"):   # said neither
        from_mapping(load(f))
    # an unknown field is the mapping's fault: the mapping is not repeated; a long value is cut
    f.write_text("robots: [panda0]\nlimits: {foo: 1, max_speed: 0.2}\n")
    with pytest.raises(ConfigError, match=r"limits: Object contains unknown field `foo`$"):
        from_mapping(load(f))
    f.write_text("robots: [panda0]\nlimits: {workspace: {low: [" + ", ".join(["0"] * 200) + "]}}\n")
    with pytest.raises(ConfigError, match=r"length <= 3, got \[0, 0, 0, 0, 0, 0, \.\.\.\]$"):
        from_mapping(load(f))


def test_a_training_setting_of_the_wrong_type_is_named_with_the_value_given():
    with pytest.raises(ConfigError, match=r"^here: epochs: Expected `int`, got `str`$"):
        config_from_mapping({"epochs": "200"}, where="here")
