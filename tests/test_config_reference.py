"""The config's groups, what --help-config and docs/config.md show of them, presets by (nearly) their name."""

import json
import re
from pathlib import Path

import pytest

from arise import config as cfg
from arise.cli import EXIT_USER_ERROR, main
from arise.config_reference import REFERENCE_COMMAND, help_config, reference

from .test_config import TABLE_1

DOCS = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def test_docs_config_md_is_the_reference_the_schema_prints() -> None:
    assert DOCS.read_text(encoding="utf-8") == reference(), f"docs/config.md is out of date: run `{REFERENCE_COMMAND}`"


def test_every_key_is_in_one_group_table_1_first_as_the_report_names_them() -> None:
    grouped = [key for group in cfg.GROUPS for key in group.model_fields]
    assert grouped == list(cfg.RunConfig.model_fields)  # each key once, config.json in the groups' order
    assert list(cfg.Table1Keys.model_fields) == list(TABLE_1)  # the report's order, its names
    assert len(grouped) == 95 and sum(map(cfg.is_advanced, grouped)) == 28


def test_which_algorithms_read_a_key_comes_from_its_group_or_its_own_mark() -> None:
    assert cfg.READ_ONLY_BY["policy_delay"] == ("td3", "crossq") and cfg.READ_ONLY_BY["target_noise"] == ("td3",)
    assert cfg.READ_ONLY_BY["initial_alpha"] == ("sac", "tqc", "crossq")  # TQC and CrossQ are SAC's kin
    assert cfg.READ_ONLY_BY["n_quantiles"] == ("tqc",)
    assert cfg.READ_ONLY_BY["actor_batch_norm"] == ("ddpg",) and cfg.READ_ONLY_BY["sigma"] == ("ddpg", "td3")
    assert cfg.READ_ONLY_BY["symmetry_loss"] == ("sac",) and cfg.READ_ONLY_BY["final_layer_init"] == ("ddpg", "td3")
    assert "gamma" not in cfg.READ_ONLY_BY and "obs_normalization" not in cfg.READ_ONLY_BY  # everyone's
    assert cfg.READ_ONLY_BY["tau"] == ("ddpg", "td3", "sac", "tqc") and cfg.READ_ONLY_BY["gae_lambda"] == cfg.ON_POLICY
    assert cfg.READ_ONLY_BY["clip_range"] == ("ppo",) and cfg.READ_ONLY_BY["max_kl"] == ("trpo",)
    assert cfg.READ_ONLY_BY["actor_learning_rate"] == (*cfg.OFF_POLICY, "ppo")  # TRPO steps by its KL bound
    assert set(cfg.READ_ONLY_BY.values()) <= {("ddpg",), ("td3",), ("sac",), ("ddpg", "td3"), ("td3", "crossq"),
                                              ("sac", "tqc", "crossq"), ("ddpg", "td3", "sac", "tqc"),
                                              ("tqc",), cfg.OFF_POLICY,
                                              cfg.ON_POLICY, ("ppo",), ("trpo",), (*cfg.OFF_POLICY, "ppo")}
    # what the others do without a key is no slip (TD3's noise is Gaussian, SAC has no batch norm) ...
    assert cfg.ignored_keys(cfg.validate({"algorithm": "td3", "noise_type": "gaussian"})) == []
    assert cfg.ignored_keys(cfg.validate({"algorithm": "sac", "actor_batch_norm": False,
                                          "final_layer_init": None})) == []
    # ... asking for something else is
    assert cfg.ignored_keys(cfg.validate({"algorithm": "td3", "noise_type": "ou", "initial_alpha": 0.5})) == [
        "initial_alpha", "noise_type"]
    # the replay memory's keys are no PPO setting, nor rollouts' a SAC one; PPO's episodes never reset at an epoch
    assert cfg.ignored_keys(cfg.validate({"algorithm": "ppo", "buffer_size": 10, "tau": 0.1, "reset": False})) == [
        "buffer_size", "tau"]
    assert cfg.ignored_keys(cfg.validate({"algorithm": "sac", "n_envs": 2, "clip_range": 0.1})) == [
        "clip_range", "n_envs"]


def test_a_groups_heading_names_every_algorithm_that_reads_one_of_its_keys() -> None:
    text = reference()  # keys read beyond their group's READ_BY widen its heading: random_warm_up, policy_delay
    assert "## Exploration" in text and "Read by DDPG, TD3, SAC, TQC and CrossQ only. Advanced levers. How the" in text
    assert "Read by TD3 and CrossQ only. Fujimoto et al. 2018" in text
    assert f"{cfg.TD3Keys.TITLE} (read by TD3 and CrossQ only" in help_config("td3/walker2d", [])


def test_help_config_shows_the_presets_values_and_marks_those_off_the_default(capsys) -> None:
    text = help_config("sac/humanoid", ["tau=0.01"])
    assert text.startswith("The config of preset sac/humanoid with --set tau=0.01")
    lines = text.splitlines()
    assert ("* tau = 0.01 (float, > 0, <= 1; default 0.001; from --set): Soft target update rate (CrossQ has no target "
            "networks).") in lines
    assert any(line.startswith('* algorithm = "sac" (one of "ddpg", "td3", "sac", "tqc", "crossq", "ppo", "trpo"; '
                               'default "ddpg"): '
                               'Learning algorithm') for line in lines)
    assert any(line.startswith("  gamma = 0.99 (float, >= 0, <= 1; the default)") for line in lines)
    assert any(line.startswith("* actor_batch_norm = false (bool; default true; read by DDPG only: not by SAC)")
               for line in lines)
    headings = [line for line in lines if re.match(r"^[A-Z]", line)][1:]  # past the introduction
    assert [h.split(" (")[0] for h in headings if " (read by " in h] == [g.TITLE for g in cfg.GROUPS]
    keys = [line[2:].split(" = ")[0] for line in lines if line[:2] in ("  ", "* ") and " = " in line]
    assert keys == list(cfg.RunConfig.model_fields)
    assert main(["train", "--help-config"]) == 0  # without a preset: the default one
    assert capsys.readouterr().out.startswith(f"The config of preset {cfg.DEFAULT_PRESET}, as")


def test_help_config_validates_what_it_shows(capsys) -> None:
    assert main(["train", "ddpg/pendulum", "--set", "tau=5", "--help-config"]) == EXIT_USER_ERROR
    assert "--set tau: Input should be less than or equal to 1" in capsys.readouterr().err


@pytest.mark.parametrize(("args", "expected"), [
    (["train", "ddpg/pendullum"], "config 'ddpg/pendullum' not found; did you mean 'ddpg/pendulum'?"),
    (["train", "walk/humanoid-mujocoo"], "did you mean 'walk/humanoid-mujoco'?"),
    (["sweep", "studies/batch-sise"], "study 'studies/batch-sise' not found; did you mean 'studies/batch-size'?"),
    (["tune", "search/ddpg-pendulm"], "search 'search/ddpg-pendulm' not found; did you mean 'search/ddpg-pendulum'?"),
])
def test_a_misspelt_preset_suggests_the_closest_one(args: list[str], expected: str, tmp_path, capsys,
                                                     monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # nothing may be written
    assert main(args) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_a_name_like_no_preset_lists_them_all(capsys) -> None:
    assert main(["train", "nothing-like-it"]) == EXIT_USER_ERROR
    assert "give a JSON file or a preset (crossq/humanoid-mujoco, crossq/pendulum, ddpg/bipedal, " in \
        capsys.readouterr().err


# What the walking recipes add to their algorithm's presets (and the runs' bookkeeping they keep)
RECIPE_KEYS = {"description", "seed", "epochs", "mirror_augmentation", "symmetry_loss", "reward_weights",
               "upright_weight", "precision", "save_buffer", "keep_policies", "eval_interval", "checkpoint_interval",
               "env_process"}


@pytest.mark.parametrize("body", ["humanoid", "humanoid-mujoco"])
def test_the_walking_recipes_are_sacs_presets_with_their_levers(body: str) -> None:
    assert f"walk/{body}" in cfg.preset_names()
    walk, sac = cfg.load(f"walk/{body}"), cfg.load(f"sac/{body}")
    assert walk.env == body and walk.algorithm == "sac"
    assert walk.mirror_augmentation and walk.symmetry_loss == 4 and walk.save_buffer and walk.precision == "auto"
    assert not walk.env_process  # as the walking runs trained
    assert cfg.differing_keys(walk, sac, RECIPE_KEYS) == set()
    assert "0601bfc" in walk.description and "docs/results.md" in walk.description
    values = json.loads((Path(cfg.__file__).parent / "presets" / "walk" / f"{body}.json").read_text())
    assert set(values) - set(json.loads((Path(cfg.__file__).parent / "presets" / "sac" / f"{body}.json")
                                        .read_text())) <= RECIPE_KEYS


@pytest.mark.parametrize("body", ["humanoid", "humanoid-mujoco"])
def test_the_crossq_walking_recipes_are_crossqs_preset_with_the_sac_recipes_levers(body: str) -> None:
    walk, crossq, sac_recipe = (cfg.load(name) for name in (f"walk/{body}-crossq", "crossq/humanoid-mujoco",
                                                            f"walk/{body}"))
    assert walk.env == body and walk.algorithm == "crossq"
    assert walk.mirror_augmentation and walk.save_buffer and walk.keep_policies and walk.precision == "auto"
    assert walk.reward_weights == sac_recipe.reward_weights and not walk.env_process
    assert walk.symmetry_loss == 0  # SAC's lever alone
    assert walk.best_check_episodes == 50  # target_return's stop as strict as the 50-episode pass test
    assert walk.best_max_falls == 1  # as the pass test allows: a faster policy that falls more is not best.pt
    assert cfg.differing_keys(walk, crossq, RECIPE_KEYS | {"env", "best_check_episodes", "best_max_falls"}) == set()
    assert "docs/results.md" in walk.description


@pytest.mark.parametrize(("recipe", "weights", "upright"), [
    ("humanoid", {"progress": 3, "joints_at_limit_cost": 5}, 0.0), ("humanoid-mujoco", {"forward": 2}, 1.0),
    ("humanoid-crossq", {"progress": 3, "joints_at_limit_cost": 5}, 0.0),
    ("humanoid-mujoco-crossq", {"forward": 2}, 1.0)])
def test_the_walking_recipes_weigh_components_their_body_reports(recipe: str, weights: dict, upright: float) -> None:
    from arise.envs.bodies import component_names, make_probe
    from arise.envs.registry import make_env

    config = cfg.load(f"walk/{recipe}")
    assert config.reward_weights == weights and config.upright_weight == upright
    env = make_env(config.env)
    try:
        assert set(weights) <= set(component_names(make_probe(env)))
    finally:
        env.close()
