import json
import re

import pytest

from arise.config import RunConfig, load, parse_overrides, read_json, validate
from arise.errors import ConfigError

TABLE_1 = {  # the report's Table 1, value for value
    "device": "gpu", "plot": "tensorflow", "render": False, "reset": True, "train": True, "load_weights": False,
    "epochs": 10000, "steps": 100, "batch_size": 64, "warm_up": 64, "actor_layers": [400, 300],
    "critic_layers": [400, 300], "actor_batch_norm": True, "critic_batch_norm": True,
    "actor_learning_rate": 0.0001, "critic_learning_rate": 0.001, "gamma": 0.99, "dropout": 0,
    "epsilon_greedy": False, "noise_threshold": 500, "noise_decay": 0.99, "reward_multiply": 1, "sigma": 0.2,
    "tau": 0.001, "theta": 0.15,
}


def test_report_preset_reproduces_table_1_exactly() -> None:
    values = read_json("ddpg/report")
    assert {k: values[k] for k in TABLE_1} == TABLE_1
    config = load("configs/ddpg/report.json")
    assert config.env == "humanoid"
    assert set(TABLE_1) <= set(RunConfig.model_fields)


def test_defaults_are_table_1() -> None:
    defaults = RunConfig()
    for key, value in TABLE_1.items():
        if key not in ("device", "plot"):  # defaults that run anywhere: cpu, all writers
            assert getattr(defaults, key) == value, key


def test_unknown_key_names_the_closest_valid_one() -> None:
    with pytest.raises(ConfigError, match="unknown key 'tua'; did you mean 'tau'"):
        validate({"tua": 0.01})
    with pytest.raises(ConfigError, match=r"unknown key 'actor_lr'; did you mean 'actor_layers'|actor_learn"):
        validate({"actor_lr": 0.01})


@pytest.mark.parametrize(("values", "message"), [
    ({"tau": -0.1}, "tau: Input should be greater than 0"),
    ({"tau": 1.5}, "tau: Input should be less than or equal to 1"),
    ({"batch_size": 512, "buffer_size": 100}, "batch_size \\(512\\) is bigger than buffer_size \\(100\\)"),
    ({"gamma": "high"}, "gamma: Input should be a valid number"),
    ({"actor_layers": [64, 0]}, "every layer needs at least one unit"),
    ({"lr_decay_milestones": [300, 100]}, "increasing order"),
    ({"load_weights": True}, "weights_path is empty"),
    ({"noise_type": "pink"}, "noise_type: Input should be 'ou' or 'gaussian'"),
    ({"precision": "bf16", "dropout": 0.1}, "precision bf16 runs DDPG's hand-derived update, which has no dropout"),
    ({"precision": "fp16"}, "precision: Input should be 'fp32', 'bf16' or 'auto'"),
    ({"obs_normalization": True, "state_range": 10}, "obs_normalization and state_range both rescale observations"),
    ({"batch_size": 1}, "batch norm needs batch_size >= 2"),  # ddpg's default nets have batch norm
    ({"sigma": float("inf")}, "sigma: Input should be a finite number"),
    ({"target_entropy": float("nan")}, "target_entropy: Input should be a finite number"),
    ({"epochs": True}, "epochs: expects numbers, got true"),
    ({"seed": 2**64}, "seed: Input should be less than 4294967296"),
    ({"actor_layers": [True, 64]}, "actor_layers: expects numbers, got \\[true, 64\\]"),
    ({"reward_weights": {"progress": True}}, "progress: a weight is a finite number, got true"),
    ({"reward_weights": {"progress": float("nan")}}, "progress: a weight is a finite number, got NaN"),
    ({"reward_weights": [2]}, "reward_weights: Input should be a valid dictionary"),
    ({"critic_layers": [64]}, "DDPG's critic needs two hidden layers at least"),  # the default algorithm is ddpg
    ({"critic_layers": []}, "critic_layers: List should have at least 1 item"),
])
def test_bad_values_fail_with_one_line(values: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as error:
        validate(values)
    assert "\n" not in str(error.value)


def test_a_one_layer_critic_is_td3s_and_sacs_to_have() -> None:  # their action enters with the state
    for algorithm in ("td3", "sac"):
        assert validate({"algorithm": algorithm, "critic_layers": [64]}).critic_layers == [64]


def test_non_json_and_non_object_configs(tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{'tau': 0.1,}")
    with pytest.raises(ConfigError, match=r"bad\.json is not valid JSON: .* line 1 column 2"):
        load(bad)
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="must hold a JSON object"):
        load(listed)
    with pytest.raises(ConfigError, match=r"config 'nope.json' not found: .*ddpg/pendulum"):
        load("nope.json")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="is not a UTF-8 text file"):
        load(binary)
    with pytest.raises(ConfigError, match=r"is a directory: give a JSON file$"):
        load(tmp_path)
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(ConfigError, match="to continue that run: arise train --resume"):
        load(tmp_path)


def test_overrides_are_json_values_and_validated() -> None:
    assert parse_overrides(["tau=0.005", "actor_layers=[64, 64]", "env=walker2d", "train=false"]) == {
        "tau": 0.005, "actor_layers": [64, 64], "env": "walker2d", "train": False}
    config = load("ddpg/pendulum", ["tau=0.005", "seed=3"])
    assert (config.tau, config.seed, config.env) == (0.005, 3, "pendulum")
    with pytest.raises(ConfigError, match="not key=value"):
        parse_overrides(["tau"])
    with pytest.raises(ConfigError, match=r"^--set sigmaa: unknown key; did you mean 'sigma'"):
        load("ddpg/pendulum", ["sigmaa=0.1"])


def test_errors_name_the_override_or_the_file_they_come_from(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"^--set tau: Input should be less than or equal to 1 \(got 5\)$"):
        load("ddpg/pendulum", ["tau=5"])
    bad_file = tmp_path / "params.json"
    bad_file.write_text('{"gamma": 2}')
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(bad_file))}: gamma: .*; --set tau: .*\(got 5\)$"):
        load(bad_file, ["tau=5"])


def test_resolved_config_round_trips_through_json(tmp_path) -> None:
    from arise.config import dump

    config = load("ddpg/pendulum", ["lr_decay_milestones=[100, 300]"])
    dump(config, tmp_path / "config.json")
    assert validate(json.loads((tmp_path / "config.json").read_text())) == config


def test_every_body_has_a_valid_ddpg_preset() -> None:
    from arise.config import preset_names
    from arise.envs.registry import REGISTRY

    names = preset_names()
    for body in REGISTRY:
        assert f"ddpg/{body}" in names
        config = load(f"ddpg/{body}")
        assert config.env == body and config.description
    humanoid = read_json("ddpg/humanoid")
    same = [k for k in TABLE_1 if k not in ("device", "plot")]  # runs on the CPU, writes every plot
    assert {k: humanoid[k] for k in same} == {k: TABLE_1[k] for k in same}


@pytest.mark.parametrize("kind", ["config", "study", "search"])
def test_every_bundled_file_loads(kind: str) -> None:
    """A preset, study or search that fails its schema fails at `arise train/sweep/tune`, not here: load them all."""
    from arise.config import preset_names
    from arise.studies.sweep import load_study
    from arise.studies.tune import load_search

    loader = {"config": load, "study": load_study, "search": load_search}[kind]
    names = preset_names(kind)
    assert names
    for name in names:
        loader(name)
