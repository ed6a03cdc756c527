import dataclasses
from typing import Any

import pytest
import yaml

from zstl.schema import keys
from zstl.config import ConfigError, Params, load_params, params_from_checkpoint, params_from_dict
from conftest import REPO


def test_committed_params_load_with_the_paper_values_and_the_measured_departures():
    p = load_params(REPO / "params.yaml")
    assert (p.w_t, p.w_coll, p.w_c, p.tau) == (1.0, 2.1, 0.1, 0.07)
    assert (p.embedding.batch_size, p.embedding.lr, p.embedding.dim) == (32, 1e-3, 512)
    # the CPU budget's departures (README, Scale): 4,000 samples, 2 + 20 epochs, one warm-up epoch of two
    assert (p.world.num_samples, p.embedding.epochs, p.embedding.warmup_epochs, p.trajectory.epochs) == (4000, 2, 1, 20)
    assert (p.trajectory.batch_size, p.trajectory.dim, p.trajectory.layers, p.trajectory.heads) == (16, 256, 2, 8)
    # departures from the paper, each a row of the README's ablation
    assert (p.trajectory.lr, p.trajectory.warmup_epochs, p.trajectory.grad_clip) == (5e-4, 2, 1.0)
    assert (p.trajectory.text_pathway, p.trajectory.text_tokens, p.trajectory.film) == ("adapter", 4, True)
    assert (p.trajectory.nll_beta, p.w_pose) == (0.5, 1.0)
    # the text pathway's departures (README, Zero-shot language)
    assert (p.trajectory.numeral_tokens, p.trajectory.text_noise, p.trajectory.stop_progress) == (2, 0.3, False)
    assert p.trajectory.mid_task == 0.5  # README, Mid-task views
    assert p.lidar.context == "history"


def _differences(default: Any, loaded: Any, name: str = "") -> list[str]:
    """The fields where two configs differ, in declaration order; ``repr`` tells 1 from 1.0."""
    if dataclasses.is_dataclass(default):
        pairs = [(getattr(default, f.name), getattr(loaded, f.name), f"{name}{f.name}") for f in dataclasses.fields(default)]
        return [d for a, b, n in pairs for d in _differences(a, b, f"{n}.")]
    return [] if repr(default) == repr(loaded) else [f"{name[:-1]}: default {default!r}, params.yaml {loaded!r}"]


def test_every_default_is_the_committed_params_yaml_value():
    differences = _differences(Params(), load_params(REPO / "params.yaml"))
    assert not differences, f"first field that differs: {differences[0]}"


@pytest.mark.parametrize(
    "patch,message",
    [
        ({"w_coll": -1}, "w_coll must be >= 0.0, got -1"),
        ({"world": {"robot_radius": 2.0}}, "world.robot_radius must be in"),
        ({"lidar": {"context": "past"}}, "lidar.context must be one of"),
        ({"world": {"num_samples": "many"}}, "world.num_samples must be an integer"),
        ({"embedding": {"epochs": 0}}, "embedding.epochs must be in [1, 100000], got 0"),
        ({"split": {"train": 0.9}}, "split.train + split.val + split.test must be 1"),
        ({"trajectory": {"heads": 7}}, "trajectory.dim (256) must be divisible by trajectory.heads (7)"),
    ],
)
def test_bad_values_name_the_key(params_dict, patch, message):
    for key, value in patch.items():
        if isinstance(value, dict):
            params_dict[key].update(value)
        else:
            params_dict[key] = value
    with pytest.raises(ConfigError) as err:
        params_from_dict(params_dict)
    assert message in str(err.value)


@pytest.mark.parametrize(
    "path,value,fixed",
    [
        (("world", "horizon"), 30, keys.HORIZON),
        (("lidar", "num_rays"), 180, keys.NUM_RAYS),
        (("world", "camera", "image_size"), 64, keys.IMAGE_SIZE),
    ],
)
def test_shapes_fixed_by_the_dataset_schema_cannot_be_changed(params_dict, path, value, fixed):
    section = _parent(params_dict, path)
    assert section[path[-1]] == fixed  # params.yaml repeats the schema's value
    section[path[-1]] = value
    with pytest.raises(ConfigError, match=f"^{'.'.join(path)} is fixed by the dataset schema .* at {fixed}, got {value}$"):
        params_from_dict(params_dict)


def test_unknown_keys_are_rejected(params_dict):
    params_dict["world"]["num_sample"] = 3
    with pytest.raises(ConfigError, match="unknown key.*world.num_sample"):
        params_from_dict(params_dict)


def _parent(raw: dict, path: tuple[str, ...]) -> dict:
    """The mapping that holds the last key of ``path``."""
    for name in path[:-1]:
        raw = raw[name]
    return raw


@pytest.mark.parametrize("path", [("world",), ("trajectory", "lr"), ("world", "camera", "fov_deg"), ("embedding", "num_threads")])
def test_a_missing_section_or_key_is_an_error_naming_it(params_dict, path):
    del _parent(params_dict, path)[path[-1]]
    with pytest.raises(ConfigError, match=f"missing key\\(s\\) in params: {'.'.join(path)}$"):
        params_from_dict(params_dict)


@pytest.mark.parametrize(
    "section,patch,message",
    [
        ("lidar", {"encoder": "gru"}, "lidar.encoder must be one of ['conv', 'bilstm'], got 'gru'"),
        ("embedding", {"pairs": {"text-text": 1.0}}, "embedding.pairs key 'text-text' must be two different of"),
        ("embedding", {"pairs": {}}, "embedding.pairs must not be empty"),
        ("trajectory", {"contrastive_pairs": {"text-depth": -1}}, "trajectory.contrastive_pairs.text-depth must be >= 0.0"),
        ("trajectory", {"grad_clip": 0}, "trajectory.grad_clip must be > 0, got 0"),
        ("world", {"zs_layout_family": "maze"}, "world.zs_layout_family must be one of ['open_room',"),
        ("vision", {"weights": 3}, "vision.weights must be a string, got 3"),
        ("trajectory", {"text_pathway": "words"}, "trajectory.text_pathway must be one of ['cls', 'adapter', 'sentence']"),
        ("trajectory", {"text_pathway": "cls", "text_tokens": 4}, "trajectory.text_tokens must be 1 with text_pathway 'cls', got 4"),
        ("trajectory", {"text_pathway": "sentence", "sentence_token": True}, "trajectory.sentence_token repeats text_pathway 'sentence'"),
    ],
)
def test_declared_bounds_and_choices_name_the_key(params_dict, section, patch, message):
    params_dict[section].update(patch)
    with pytest.raises(ConfigError) as err:
        params_from_dict(params_dict)
    assert message in str(err.value)


def test_bad_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("data: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "missing.yaml")


def test_a_duplicate_key_is_an_error_naming_it_and_its_line(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("seed: 0\ntrajectory:\n  lr: 0.001\n  lr: 0.0005\n")
    with pytest.raises(ConfigError, match=r"not valid YAML: duplicate key 'lr' \(line 4, column 3\)$"):
        load_params(path)


def test_an_empty_file_is_an_error(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("# nothing here\n")
    with pytest.raises(ConfigError, match="params.yaml is empty"):
        load_params(path)


def test_exponents_without_a_dot_are_numbers(tmp_path, params_dict):
    params_dict["trajectory"]["lr"] = "LR"
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params_dict).replace("lr: LR", "lr: 1e-4"))
    assert load_params(path).trajectory.lr == 1e-4


def test_params_are_frozen(params_dict):
    p = params_from_dict(params_dict)
    with pytest.raises(Exception):
        p.world.num_samples = 3  # type: ignore[misc]
    assert yaml.safe_dump(params_dict)


def test_a_checkpoint_written_before_the_stop_settings_loads_without_stopping(params_dict):
    """A checkpoint's params from before the stop settings existed get the values it was trained
    with; params.yaml stays strict, and any other missing key is still refused."""
    old = yaml.safe_load(yaml.safe_dump(params_dict))
    del old["w_stop"], old["trajectory"]["supervise_padding"], old["trajectory"]["stop_head"], old["evaluate"]["max_steps"]
    del old["evaluate"]["replan_horizon"]
    params = params_from_checkpoint(old)
    assert not params.trajectory.supervise_padding and not params.trajectory.stop_head and params.w_stop == 0.0
    assert params.evaluate.replan_horizon == "receding"
    with pytest.raises(ConfigError, match="missing key.*w_stop"):
        params_from_dict(old)
    del old["trajectory"]["lr"]
    with pytest.raises(ConfigError, match="missing key.*trajectory.lr"):
        params_from_checkpoint(old)


def test_a_checkpoint_written_with_the_data_section_loads_as_the_world(params_dict):
    """The world section was once named ``data``: a checkpoint's params under that name load; params.yaml
    must use the current name."""
    old = yaml.safe_load(yaml.safe_dump(params_dict))
    old["data"] = old.pop("world")
    assert params_from_checkpoint(old) == params_from_dict(params_dict)
    with pytest.raises(ConfigError, match="data"):
        params_from_dict(old)


def test_a_training_stage_seed_defaults_to_the_top_level_one(params_dict):
    params = params_from_dict(params_dict)
    assert params.trajectory.seed is None and params.trajectory.training_seed(params.seed) == params.seed
    params_dict["trajectory"]["seed"], params_dict["embedding"]["seed"] = 3, 0
    params = params_from_dict(params_dict)
    assert params.trajectory.training_seed(7) == 3 and params.embedding.training_seed(7) == 0
    params_dict["trajectory"]["seed"] = -1
    with pytest.raises(ConfigError, match="trajectory.seed must be >= 0"):
        params_from_dict(params_dict)


def test_a_checkpoint_written_before_the_text_and_seed_settings_loads_as_it_was_trained(params_dict):
    old = yaml.safe_load(yaml.safe_dump(params_dict))
    added = ("numeral_tokens", "sentence_token", "text_noise", "token_dropout", "stop_progress", "stop_length", "stop_count", "seed", "mid_task", "mid_task_categories", "modes", "mode_spread", "mode_margin", "score_fit_steps", "score_fit_lr", "score_fit_margin", "score_fit_views")
    for key in added:
        del old["trajectory"][key]
    del old["w_mode"]
    del old["world"]["uniform_values"]
    del old["embedding"]["seed"]
    params = params_from_checkpoint(old)
    assert params.trajectory.numeral_tokens == 0 and not params.trajectory.sentence_token
    assert params.trajectory.text_noise == 0.0 and params.trajectory.token_dropout == 0.0 and not params.trajectory.stop_progress
    assert params.trajectory.seed is None and params.embedding.seed is None
    assert params.trajectory.mid_task == 0.0 and not params.trajectory.stop_length and not params.trajectory.stop_count
    assert params.trajectory.mid_task_categories == "perception"
    assert not params.world.uniform_values
    assert params.trajectory.modes == 1 and params.trajectory.mode_spread == 0.0 and params.trajectory.mode_margin == 0.0
    assert params.trajectory.score_fit_steps == 0  # the jointly trained scores, as such a checkpoint was made
    assert params.trajectory.score_fit_views == "start"  # a refit read the start views before the setting existed


@pytest.mark.parametrize(
    "key, valid, invalid",
    [("mid_task_categories", ("perception", "all"), "words"), ("score_fit_views", ("start", "all"), "mid_task")],
)
def test_a_trajectory_choice_takes_its_values_and_refuses_others(params_dict, key, valid, invalid):
    for value in valid:
        params_dict["trajectory"][key] = value
        assert getattr(params_from_dict(params_dict).trajectory, key) == value
    params_dict["trajectory"][key] = invalid
    with pytest.raises(ConfigError, match=f"trajectory.{key}"):
        params_from_dict(params_dict)


def test_score_fit_steps_are_a_non_negative_count(params_dict):
    params_dict["trajectory"].update(modes=2, score_fit_steps=100)
    assert params_from_dict(params_dict).trajectory.score_fit_steps == 100
    params_dict["trajectory"]["score_fit_steps"] = -1
    with pytest.raises(ConfigError, match="trajectory.score_fit_steps"):
        params_from_dict(params_dict)


def test_mode_margin_is_a_non_negative_gap(params_dict):
    params_dict["trajectory"]["mode_margin"] = 0.05
    assert params_from_dict(params_dict).trajectory.mode_margin == 0.05
    params_dict["trajectory"]["mode_margin"] = -0.05
    with pytest.raises(ConfigError, match="trajectory.mode_margin"):
        params_from_dict(params_dict)


def test_mode_spread_is_a_share(params_dict):
    params_dict["trajectory"]["mode_spread"] = 0.2
    assert params_from_dict(params_dict).trajectory.mode_spread == 0.2
    params_dict["trajectory"]["mode_spread"] = -0.1
    with pytest.raises(ConfigError, match="trajectory.mode_spread"):
        params_from_dict(params_dict)


def test_mid_task_is_a_probability(params_dict):
    params_dict["trajectory"]["mid_task"] = 0.25
    assert params_from_dict(params_dict).trajectory.mid_task == 0.25
    params_dict["trajectory"]["mid_task"] = 1.5
    with pytest.raises(ConfigError, match="trajectory.mid_task"):
        params_from_dict(params_dict)
