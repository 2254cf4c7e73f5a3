import csv
import json
import shutil

import numpy as np
import pytest

from arise.cli import EXIT_USER_ERROR, main
from arise.config import RunConfig
from arise.errors import AriseError, CheckpointError, ConfigError
from arise.studies.aggregate import (
    Group,
    bootstrap_ci,
    drop_after_best,
    first_standing,
    iqm,
    load_groups,
    standing,
    table,
)
from arise.studies.sweep import load_study, run_sweep, write_summary
from arise.training.logs import read_csv

TINY = {"epochs": 2, "steps": 50, "warm_up": 20, "batch_size": 8, "actor_layers": [8, 8], "critic_layers": [8, 8],
        "eval_interval": 1, "eval_episodes": 1, "plot": "none"}


def write_study(tmp_path, **spec) -> str:
    path = tmp_path / "study.json"
    path.write_text(json.dumps({"name": "tiny", "base": "ddpg/pendulum", "set": TINY, **spec}))
    return str(path)


def test_grid_expands_over_values_and_seeds(tmp_path) -> None:
    study = load_study(write_study(tmp_path, grid={"batch_size": [8, 16], "tau": [0.01, 0.1]}, seeds=3))
    assert len(study.runs) == 2 * 2 * 3
    assert study.runs[0].name == "batch_size=8,tau=0.01,seed=0"
    assert {r.config.seed for r in study.runs} == {0, 1, 2}
    assert {(r.config.batch_size, r.config.tau) for r in study.runs} == {(8, 0.01), (8, 0.1), (16, 0.01), (16, 0.1)}
    assert len({r.group for r in study.runs}) == 4
    assert {r.config.threads for r in study.runs} == {1}  # workers share the cores ...
    more = load_study(write_study(tmp_path, set={**TINY, "threads": 2}))
    assert more.runs[0].config.threads == 2  # ... unless the study gives its runs more
    chosen = load_study(write_study(tmp_path, set={**TINY, "epochs": 1, "threads": 0}))  # torch's own choice
    assert run_sweep(chosen, tmp_path / "sweep") == {"base,seed=0": "trained"}  # counted as one thread a worker


def test_a_study_that_moves_its_runs_end_resumes_them_to_the_new_one(tmp_path) -> None:
    sweep = tmp_path / "sweep"
    stopping = load_study(write_study(tmp_path, set={**TINY, "epochs": 3, "target_return": -1e6}))
    assert run_sweep(stopping, sweep, workers=1) == {"base,seed=0": "trained"}
    assert read_csv(sweep / "base,seed=0" / "metrics.csv")["step"] == [50]  # Pendulum never falls: reached at once
    assert run_sweep(stopping, sweep, workers=1) == {"base,seed=0": "skipped"}
    lifted = load_study(write_study(tmp_path, set={**TINY, "epochs": 3, "target_return": None}))
    assert run_sweep(lifted, sweep, workers=1) == {"base,seed=0": "resumed"}
    assert read_csv(sweep / "base,seed=0" / "metrics.csv")["step"] == [50, 100, 150]


def test_a_partial_run_resumes_with_the_bookkeeping_the_study_changed(tmp_path) -> None:
    from arise.training import checkpoint

    sweep = tmp_path / "sweep"
    run_sweep(load_study(write_study(tmp_path, set=TINY)), sweep, workers=1)
    changed = load_study(write_study(tmp_path, set={**TINY, "epochs": 3, "best_check_episodes": 2,
                                                    "best_max_falls": 0, "plot": "all"}))
    assert run_sweep(changed, sweep, workers=1) == {"base,seed=0": "resumed"}
    trained = json.loads((sweep / "base,seed=0" / "config.json").read_text())
    assert (trained["epochs"], trained["best_check_episodes"], trained["best_max_falls"]) == (3, 2, 0)
    assert trained["plot"] == "none"  # a sweep's runs leave plots to `arise plot`
    assert checkpoint.load(sweep / "base,seed=0")["progress"]["best_scored_on"] == [1, 2]  # best.pt scored anew


def test_a_studys_workers_is_its_default_and_the_command_line_overrides_it(tmp_path, monkeypatch) -> None:
    import arise.studies.sweep as sweep_module

    def no_pool(*args, **kwargs):
        raise AssertionError("a pool of workers was started")

    monkeypatch.setattr(sweep_module, "ProcessPoolExecutor", no_pool)
    one_at_a_time = load_study(write_study(tmp_path, seeds=[0, 1], workers=1, set={**TINY, "epochs": 1}))
    assert one_at_a_time.workers == 1
    assert set(run_sweep(one_at_a_time, tmp_path / "sweep").values()) == {"trained"}  # in this process, in turn
    with pytest.raises(AssertionError, match="a pool of workers was started"):
        run_sweep(load_study(write_study(tmp_path, seeds=[2, 3], workers=1, set={**TINY, "epochs": 1})),
                  tmp_path / "sweep", workers=2)
    for bad in (0, 1.5, "2"):
        with pytest.raises(ConfigError, match="workers must be a whole number >= 1"):
            load_study(write_study(tmp_path, workers=bad))


def test_bad_studies_fail_before_running(tmp_path) -> None:
    with pytest.raises(ConfigError, match="unknown key 'batchsize'; did you mean 'batch_size'"):
        load_study(write_study(tmp_path, grid={"batchsize": [8]}))
    with pytest.raises(ConfigError, match=r"study 'nofile.json' not found: .* a bundled study \(studies/batch-size"):
        load_study("nofile.json")
    with pytest.raises(ConfigError, match="unknown study keys"):
        load_study(write_study(tmp_path, grids={}))
    with pytest.raises(ConfigError, match="non-empty list"):
        load_study(write_study(tmp_path, grid={"tau": 0.1}))
    for seeds in (0, "abc", [-1], []):
        with pytest.raises(ConfigError, match="seeds must be a count >= 1 or a non-empty list"):
            load_study(write_study(tmp_path, seeds=seeds))
    with pytest.raises(ConfigError, match=r"seeds \[0, 1, 0\] repeat a seed"):
        load_study(write_study(tmp_path, seeds=[0, 1, 0]))
    for where in ({"grid": {"seed": [1, 2]}}, {"set": {**TINY, "seed": 3}}):
        with pytest.raises(ConfigError, match="give seeds in 'seeds', not as a 'seed' in 'grid' or 'set'"):
            load_study(write_study(tmp_path, **where))
    with pytest.raises(ConfigError, match="'grid' and 'set' must be JSON objects"):
        load_study(write_study(tmp_path, grid=[{"tau": [0.1]}]))
    with pytest.raises(ConfigError, match="name must be a plain directory name"):
        load_study(write_study(tmp_path, name="../../elsewhere"))
    run_config = tmp_path / "run-config.json"
    run_config.write_text(json.dumps({"algorithm": "ddpg", "env": "pendulum", "tau": 0.01}))
    with pytest.raises(ConfigError, match=r"run-config\.json is a run config, not a study: arise train"):
        load_study(str(run_config))
    with pytest.raises(ConfigError, match=r"study '.*' is a directory: give a JSON file"):
        load_study(str(tmp_path))
    with pytest.raises(ConfigError, match=r"no left-right mirror is known for Pendulum-v1 .*symmetry_loss 0 \(run "
                       r"mirror_augmentation=true,seed=0\)"):  # a trainer's own check, made before any run trains
        load_study(write_study(tmp_path, grid={"mirror_augmentation": [False, True]}))
    for base in (5, None, ""):
        with pytest.raises(ConfigError, match="'base' must name a preset or config file"):
            load_study(write_study(tmp_path, base=base))
    with pytest.raises(ConfigError, match="unknown environment 'pendulun'; did you mean 'pendulum'"):
        load_study(write_study(tmp_path, grid={"env": ["pendulum", "pendulun"]}))
    for grid in ({"tau": [0.1, 0.1]}, {"epochs": [2, 2.0]}):
        with pytest.raises(ConfigError, match=r"the grid gives the same run more than once \(.*seed=0\); give each"):
            load_study(write_study(tmp_path, grid=grid))


def test_sweep_runs_summarises_and_resumes_an_interrupted_sweep(tmp_path) -> None:
    study = load_study(write_study(tmp_path, grid={"tau": [0.01, 0.1]}, seeds=[0, 1]))
    sweep = tmp_path / "sweep"
    assert set(run_sweep(study, sweep, workers=2).values()) == {"trained"}
    with (sweep / "summary.csv").open() as handle:
        summary = list(csv.DictReader(handle))
    assert [row["seed"] for row in summary] == ["0", "1", "0", "1"]
    assert [row["steps"] for row in summary] == ["100"] * 4 and all(row["final_eval"] for row in summary)
    # interrupt: one run lost its last epoch (older checkpoint), one never got past its start
    unfinished = sweep / study.runs[1].name
    (unfinished / "checkpoints" / "latest.pt").unlink()
    logged = (unfinished / "metrics.csv").read_bytes()
    longer = load_study(write_study(tmp_path, grid={"tau": [0.01, 0.1]}, seeds=[0, 1],
                                    set={**TINY, "epochs": 3}))
    outcomes = run_sweep(longer, sweep, workers=1)
    assert outcomes[longer.runs[1].name] == "trained"  # no checkpoint: started again
    assert (sweep / f"{study.runs[1].name}.unfinished" / "metrics.csv").read_bytes() == logged  # its data kept aside
    assert outcomes[longer.runs[0].name] == "resumed"  # checkpoint at epoch 2 of 3: continued
    assert read_csv(sweep / longer.runs[0].name / "metrics.csv")["step"] == [50, 100, 150]
    assert set(run_sweep(longer, sweep, workers=1).values()) == {"skipped"}


def test_a_damaged_metrics_file_leaves_the_summary_as_it_was(tmp_path) -> None:
    study = load_study(write_study(tmp_path, seeds=1, set=TINY))
    sweep = tmp_path / "sweep"
    run_sweep(study, sweep, workers=1)
    summary = (sweep / "summary.csv").read_bytes()
    metrics = sweep / study.runs[0].name / "metrics.csv"
    header, *rows = metrics.read_text().splitlines()
    last = rows[-1].split(",")
    # a row of the wrong length (not the last: that one is taken as cut short by a kill); a last row without a step
    for damaged in ([*rows, "junk", rows[-1]], [*rows, ",".join([last[0], "", *last[2:]])]):
        metrics.write_text("\n".join([header, *damaged]) + "\n")
        with pytest.raises(AriseError, match="damaged"):
            write_summary(study, sweep)
        assert (sweep / "summary.csv").read_bytes() == summary


def test_a_study_whose_settings_changed_is_refused_before_its_old_runs_are_filed_under_them(tmp_path) -> None:
    sweep = tmp_path / "sweep"
    run_sweep(load_study(write_study(tmp_path, seeds=1, set={**TINY, "tau": 0.01})), sweep, workers=1)
    run_dir = sweep / "base,seed=0"
    metrics = (run_dir / "metrics.csv").read_text()
    edited = load_study(write_study(tmp_path, seeds=[0, 1], set={**TINY, "tau": 0.5, "epochs": 3}))
    for workers in (1, 2):  # refused before any worker starts: no other run trains on the edited settings
        with pytest.raises(ConfigError, match=r"'.*base,seed=0' was trained with tau=0.01, not what the study gives "
                           "it now: the study changed; move that directory away"):
            run_sweep(edited, sweep, workers=workers)
        assert (run_dir / "metrics.csv").read_text() == metrics and not (sweep / "base,seed=1").exists()
    # a resume may change reward_weights, but results learnt with other ones are not the study's
    trained = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(json.dumps({**trained, "reward_weights": {"progress": 2.0}}))
    same = load_study(write_study(tmp_path, seeds=1, set={**TINY, "tau": 0.01}))
    with pytest.raises(ConfigError, match=r"was trained with reward_weights=\{'progress': 2.0\}, not what"):
        run_sweep(same, sweep, workers=1)
    (run_dir / "config.json").write_text(json.dumps(trained))
    # a longer study of the same settings is no change: its run goes on
    longer = load_study(write_study(tmp_path, seeds=1, set={**TINY, "tau": 0.01, "epochs": 3}))
    assert run_sweep(longer, sweep, workers=1) == {"base,seed=0": "resumed"}


def test_a_run_with_a_corrupt_checkpoint_stops_the_sweep_and_keeps_its_data(tmp_path) -> None:
    study = load_study(write_study(tmp_path, seeds=1))
    sweep = tmp_path / "sweep"
    run_sweep(study, sweep, workers=1)
    run_dir = sweep / study.runs[0].name
    (run_dir / "checkpoints" / "latest.pt").write_bytes(b"\x00" * 64)
    metrics = (run_dir / "metrics.csv").read_text()
    with pytest.raises(CheckpointError, match=r"is corrupt .* was left as it is: move it away"):
        run_sweep(study, sweep, workers=1)
    assert (run_dir / "metrics.csv").read_text() == metrics


def test_iqm_and_bootstrap_match_definitions() -> None:
    assert iqm(np.array([1.0, 2, 3, 4, 5, 6, 7, 8])) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm(np.array([0.0, 1, 2, 100])) == pytest.approx(1.5)
    lo, hi = bootstrap_ci(np.random.default_rng(0).normal(10, 1, 200))
    assert lo < 10 < hi and hi - lo == pytest.approx(2 * 1.96 / np.sqrt(200), rel=0.2)


def test_plot_aggregates_a_sweep(tmp_path, capsys) -> None:
    sweep = tmp_path / "sweep"
    run_sweep(load_study(write_study(tmp_path, grid={"tau": [0.01, 0.1]}, seeds=[0, 1])), sweep, workers=1)
    groups = load_groups([sweep])
    assert set(groups) == {"tau=0.01", "tau=0.1"} and groups["tau=0.1"].returns.shape == (2, 2)
    assert table(groups).count("\n") == 3 and "mean over the run" in table(groups)
    assert main(["plot", str(sweep), "--title", "tiny"]) == 0
    assert (sweep / "tiny.png").stat().st_size > 1000 and "IQM" in (sweep / "tiny.md").read_text()
    assert main(["plot", str(sweep), "--title", "SAC/x: y"]) == 0  # a title is not a path
    assert (sweep / "SAC_x_ y.png").is_file() and not (sweep / "SAC").exists()
    # a second sweep beside it (e.g. a tuned config against the preset): groups named after their sweeps
    other = tmp_path / "other"
    run_sweep(load_study(write_study(tmp_path, seeds=[0])), other, workers=1)
    assert set(load_groups([sweep, other])) == {"sweep: tau=0.01", "sweep: tau=0.1", "other"}
    assert main(["sweep", str(tmp_path / "missing.json")]) == EXIT_USER_ERROR
    assert "not found" in capsys.readouterr().err
    assert main(["plot", str(tmp_path)]) == EXIT_USER_ERROR
    assert "neither a sweep directory" in capsys.readouterr().err


def test_stability_measures_by_hand() -> None:
    returns = np.array([[1.0, 5.0, 2.0, 4.0], [0.0, 1.0, 2.0, 3.0], [3.0, 1.0, 0.5, 2.0]])
    assert drop_after_best(returns).tolist() == [3.0, 0.0, 2.5]  # best 5 then 2; best last; best first then 0.5
    falls = np.array([[3, 1, 0, 0], [2, 2, 2, 1], [0, 4, 0, 0]], dtype=float)
    g = Group("g", np.array([10, 20, 30, 40]), returns, np.array([[0.1, 0.2, 0.3, 0.4]] * 3), falls,
              np.zeros((3, 1)), np.array([10]))
    assert first_standing(g) == [2, None, 0]
    assert standing(g) == "2 of 3, median 20 steps (0.20 h)"  # the median of steps 30 and 10
    assert standing(Group("p", g.steps, returns, g.hours, np.zeros_like(falls), g.critic_loss, g.loss_steps)) == \
        "no falls in any evaluation"


def test_plot_compares_on_policy_runs_at_equal_wall_clock(tmp_path, capsys) -> None:
    from arise.config import validate
    from arise.training.run import train

    for seed in (0, 1):
        train(validate({"algorithm": "ppo", "env": "pendulum", "steps": 64, "n_envs": 2, "batch_size": 32,
                        "n_epochs": 1, "epochs": 3, "actor_layers": [8], "critic_layers": [8], "eval_interval": 1,
                        "eval_episodes": 1, "plot": "none", "seed": seed, "threads": 1}), tmp_path, f"s{seed}")
    runs = [str(tmp_path / f"s{seed}") for seed in (0, 1)]
    hours = max(read_csv(tmp_path / f"s{seed}" / "metrics.csv")["time/elapsed_s"][1] for seed in (0, 1)) / 3600
    cut = load_groups([tmp_path / "s0", tmp_path / "s1"], seeds_of="ppo", hours=hours)["ppo"]
    assert cut.steps.tolist() == [64, 128] and cut.critic_loss.shape == (2, 2)  # the value loss, to the band's end
    assert main(["plot", *runs, "--seeds-of", "ppo", "--x", "hours", "--out", str(tmp_path / "t.png")]) == 0
    assert "| ppo | 2 | 192 (0.00 h) |" in (tmp_path / "t.md").read_text()
    assert main(["plot", *runs, "--seeds-of", "ppo", "--hours", "1e-12"]) == EXIT_USER_ERROR
    assert "did not evaluate within 1e-12 hours of training" in capsys.readouterr().err


def test_plot_pools_runs_trained_apart_as_the_seeds_of_one_band(tmp_path, capsys) -> None:
    from arise.config import load
    from arise.training.run import train

    def run(name: str, *overrides: str) -> str:
        settings = [f"{k}={json.dumps(v)}" for k, v in TINY.items()] + list(overrides)
        train(load("ddpg/pendulum", settings), tmp_path, name)
        return str(tmp_path / name)

    # a resumable setting (epochs, checkpoint_interval) may differ; the band covers what all runs have
    seeds = [run("s0", "seed=0"), run("s1", "seed=1"), run("s2", "seed=2", "epochs=3", "checkpoint_interval=1")]
    groups = load_groups([tmp_path / "s0", tmp_path / "s1", tmp_path / "s2"], seeds_of="DDPG, Pendulum")
    assert list(groups) == ["DDPG, Pendulum"] and groups["DDPG, Pendulum"].returns.shape == (3, 2)
    assert main(["plot", *seeds, "--seeds-of", "DDPG, Pendulum", "--out", str(tmp_path / "band.png")]) == 0
    assert "| DDPG, Pendulum | 3 |" in (tmp_path / "band.md").read_text()
    # evaluated at other steps (a resume may change eval_interval): only the shared steps are pooled
    run("s3", "seed=3", "epochs=4", "eval_interval=2")
    pooled = load_groups([tmp_path / "s2", tmp_path / "s3"], seeds_of="x")["x"]
    assert pooled.steps.tolist() == [100] and pooled.returns.shape == (2, 1)
    assert main(["plot", seeds[0], seeds[0], "--seeds-of", "x"]) == EXIT_USER_ERROR
    assert "named twice" in capsys.readouterr().err
    assert main(["plot", seeds[0], run("again", "seed=0"), "--seeds-of", "x"]) == EXIT_USER_ERROR
    assert "same seed" in capsys.readouterr().err
    other = run("tau", "seed=5", "tau=0.5")
    assert main(["plot", seeds[0], other, "--seeds-of", "x"]) == EXIT_USER_ERROR
    assert "differ in tau: only runs that differ in their seed can be pooled" in capsys.readouterr().err
    # a resume may turn reward_weights or mirror_augmentation on, but the runs then learn other things
    for key, value in (("reward_weights", {"progress": 2.0}), ("mirror_augmentation", True)):
        changed = shutil.copytree(tmp_path / "s1", tmp_path / key)
        config = json.loads((changed / "config.json").read_text())
        (changed / "config.json").write_text(json.dumps({**config, "seed": 7, key: value}))
        assert main(["plot", seeds[0], str(changed), "--seeds-of", "x"]) == EXIT_USER_ERROR
        assert f"differ in {key}: only runs" in capsys.readouterr().err
    edited = shutil.copytree(tmp_path / "s1", tmp_path / "seed-list")
    (edited / "config.json").write_text(json.dumps({**json.loads((edited / "config.json").read_text()), "seed": [1]}))
    assert main(["plot", seeds[0], str(edited), "--seeds-of", "x"]) == EXIT_USER_ERROR
    assert "gives seed [1], not a whole number" in capsys.readouterr().err
    # a run started before a key existed has that key's default: it pools with runs that name it (any key,
    # reward_weights' dict default included)
    whole = json.loads((tmp_path / "s1" / "config.json").read_text())
    defaults = json.loads(RunConfig().model_dump_json())
    for key in sorted(key for key in whole if key != "seed" and whole[key] == defaults[key]):
        (tmp_path / "s1" / "config.json").write_text(json.dumps({k: v for k, v in whole.items() if k != key}))
        assert load_groups([tmp_path / "s0", tmp_path / "s1"], seeds_of="x")["x"].returns.shape == (2, 2), key


def test_plot_refuses_what_it_would_pool_or_overwrite_unasked(tmp_path, capsys, monkeypatch) -> None:
    from arise.config import load
    from arise.training.run import train

    def run(root, name: str, *overrides: str) -> str:
        settings = [f"{k}={json.dumps(v)}" for k, v in TINY.items()] + list(overrides)
        train(load("ddpg/pendulum", settings), root, name)
        return str(root / name)

    first, same_name = run(tmp_path, "p"), run(tmp_path / "elsewhere", "p", "seed=1")
    assert main(["plot", first, first + "/"]) == EXIT_USER_ERROR  # one run, named twice
    assert "/p' is named twice: its runs would count twice" in capsys.readouterr().err
    assert main(["plot", first, same_name]) == EXIT_USER_ERROR  # two runs, one label: not silently seeds
    assert "'p' names runs of different directories" in capsys.readouterr().err
    # runs that never evaluated at a common step have no curve in common
    late = run(tmp_path, "late", "seed=2", "epochs=3", "eval_interval=3")
    assert main(["plot", first, late, "--seeds-of", "x"]) == EXIT_USER_ERROR
    assert "never evaluated at the same step" in capsys.readouterr().err
    # the table beside the figure never replaces a file plot did not write
    notes = tmp_path / "notes.md"
    notes.write_text("# my notes\n")
    assert main(["plot", first, "--out", str(tmp_path / "notes.png")]) == EXIT_USER_ERROR
    assert f"'{notes}' exists and arise plot did not write it" in capsys.readouterr().err
    assert notes.read_text() == "# my notes\n"
    assert main(["plot", first, "--out", str(tmp_path / "table.png")]) == 0
    assert main(["plot", first, "--out", str(tmp_path / "table.png")]) == 0  # its own table: rewritten
    assert "| p | 1 | 100 (0.00 h) |" in (tmp_path / "table.md").read_text()  # the final step is named
    monkeypatch.chdir(first)
    assert main(["plot", "."]) == 0 and (tmp_path / "p" / "p.png").is_file()  # named after the directory
    (tmp_path / "best").symlink_to(first)  # a link is named as the link, not as its target
    assert main(["plot", str(tmp_path / "best")]) == 0 and (tmp_path / "p" / "best.png").is_file()


def test_a_diverged_run_is_recorded_and_the_sweep_finishes(tmp_path, monkeypatch) -> None:
    import arise.training.run
    from arise.errors import DivergedError

    real_train = arise.training.run.train

    def train_diverging_at_tau_01(config, runs_root, name, on_evaluation=None):
        if config.tau == 0.1:  # as a run whose agent turned NaN would end
            (runs_root / name).mkdir(parents=True)
            raise DivergedError("the agent diverged at step 7: its policy returned a non-finite action")
        return real_train(config, runs_root, name, on_evaluation)

    monkeypatch.setattr(arise.training.run, "train", train_diverging_at_tau_01)
    study = load_study(write_study(tmp_path, grid={"tau": [0.01, 0.1]}))
    sweep = tmp_path / "sweep"
    outcomes = run_sweep(study, sweep, workers=1)
    assert outcomes == {study.runs[0].name: "trained", study.runs[1].name: "diverged"}
    assert "diverged at step 7" in (sweep / study.runs[1].name / "DIVERGED").read_text()
    assert (sweep / "sweep.json").is_file()  # the summary is written: the sweep finished
    assert run_sweep(study, sweep, workers=1) == {study.runs[0].name: "skipped", study.runs[1].name: "diverged"}


def test_a_run_that_refuses_to_train_fails_alone_and_is_named_once_the_others_end(tmp_path) -> None:
    # Pendulum reports no reward components: a run reweighing one refuses in its trainer, after the study loaded
    study = load_study(write_study(tmp_path, grid={"reward_weights": [{"progress": 2}, {}]}))
    sweep = tmp_path / "sweep"
    with pytest.raises(AriseError, match=r'^1 of 2 runs failed \(the others ended, summary written\): '
                       r'reward_weights=\{"progress":2\},seed=0: reward_weights names progress, not a reward '
                       r"component of pendulum .*; fix what each names and run the sweep again to train them$"):
        run_sweep(study, sweep, workers=1)
    assert read_csv(sweep / study.runs[1].name / "metrics.csv")["step"] == [50, 100]  # the run after it trained
    with open(sweep / "summary.csv") as summary:
        assert [row["final_eval"] != "" for row in csv.DictReader(summary)] == [False, True]


def test_a_run_another_sweep_is_training_is_left_alone(tmp_path) -> None:
    import fcntl
    import os

    from arise.studies.sweep import execute

    study = load_study(write_study(tmp_path, seeds=1))
    run_dir = tmp_path / "sweep" / study.runs[0].name
    run_dir.mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("epoch,step\n0,50\n")  # its first epoch, no checkpoint yet
    fd = os.open(run_dir / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # that sweep's trainer holds it
        assert execute(study.runs[0], str(tmp_path / "sweep")) == "busy"
    finally:
        os.close(fd)
    assert (run_dir / "metrics.csv").read_text() == "epoch,step\n0,50\n"  # neither set aside nor trained over
    assert execute(study.runs[0], str(tmp_path / "sweep")) == "trained"  # once free: set aside, trained afresh
    assert (tmp_path / "sweep" / f"{study.runs[0].name}.unfinished" / "metrics.csv").is_file()
