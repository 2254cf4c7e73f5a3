"""The Ray Tune executor for `arise sweep --ray ADDRESS`: one Tune trial per unfinished run.

Each trial runs `sweep.execute` on as many CPUs of the cluster as its runs' threads (one unless the study sets
more) and reports every evaluation to Tune (`step`, `eval_return`, `eval_std`), so Tune's tools and dashboards
follow the sweep as it goes.
The sweep directory must be reachable at the same path from every node (a shared filesystem);
on one machine that is automatic. Tune's own records go to `<sweep>/ray-tune/`.
"""

from __future__ import annotations

import socket
from pathlib import Path

from arise.errors import AriseError
from arise.studies.sweep import DIVERGED, Run, Study, cores_a_run, execute, status
from arise.training.evaluation import Evaluation

TUNE_DIR = "ray-tune"


def _import_ray() -> tuple:  # (ray, ray.tune), or a one-line error naming the extra
    try:
        import ray
        from ray import tune
    except ImportError:
        raise AriseError("the Ray executor needs Ray Tune: pip install 'arise[ray]'") from None
    return ray, tune


def _check_reachable(address: str) -> None:
    """Fail in seconds on a wrong HOST:PORT: ray.init would retry for minutes."""
    if address == "auto":
        return  # ray.init fails at once when no local cluster runs
    host, _, port = address.removeprefix("ray://").rpartition(":")
    hint = "start one with 'ray start --head' and pass the address it prints, or --ray auto on its machine"
    if not host or not port.isdigit():
        raise AriseError(f"--ray {address!r} is not HOST:PORT or 'auto'; {hint}")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as error:
        raise AriseError(f"no Ray cluster answers at {address} ({error.strerror or error}); {hint}") from None


def _trial(config: dict, runs: dict[str, Run], sweep_dir: str) -> None:
    from ray import tune

    def report(step: int, evaluation: Evaluation) -> None:
        tune.report({"step": step, "eval_return": evaluation.mean, "eval_std": evaluation.std})

    execute(runs[config["run"]], sweep_dir, report)


def run_on_ray(study: Study, sweep_dir: Path, address: str, max_concurrent: int | None = None) -> list[str]:
    """Connect to the cluster at `address` ('auto' finds a local one), run the unfinished runs as Tune
    trials and return each run's outcome, in the study's order. Failed trials raise one error naming
    them, after the rest finish."""
    ray, tune = _import_ray()
    states = {run.name: status(sweep_dir / run.name, run.config) for run in study.runs}
    pending = {run.name: run for run in study.runs if states[run.name] not in ("done", "diverged")}
    if pending:
        _check_reachable(address)
        try:
            ray.init(address=address, log_to_driver=False, ignore_reinit_error=True)
        except (ConnectionError, ValueError, RuntimeError) as error:
            raise AriseError(f"cannot join the Ray cluster at {address!r} ({error}); if it uses token "
                             "authentication, set RAY_AUTH_MODE=token and RAY_AUTH_TOKEN as on its nodes") from None
        trainable = tune.with_resources(tune.with_parameters(_trial, runs=pending, sweep_dir=str(sweep_dir)),
                                        {"cpu": cores_a_run(pending.values())})
        tuner = tune.Tuner(
            trainable,
            param_space={"run": tune.grid_search(list(pending))},
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent),
            run_config=tune.RunConfig(storage_path=str(sweep_dir / TUNE_DIR), name=study.name, verbose=0),
        )
        try:
            results = tuner.fit()
        finally:
            ray.shutdown()  # disconnects this driver; the cluster keeps running
        failed = sorted(result.config["run"] for result in results if result.error is not None)
        if failed:
            raise AriseError(f"{len(failed)} of {len(pending)} runs failed on Ray: {', '.join(failed)}; their "
                             f"errors are in {sweep_dir / TUNE_DIR}; run the sweep again to retry them")
    outcome = {"new": "trained", "partial": "resumed", "done": "skipped"}
    return ["diverged" if (sweep_dir / run.name / DIVERGED).is_file() else outcome[states[run.name]]
            for run in study.runs]
