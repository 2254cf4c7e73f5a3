"""The run config: the report's `params.json` (Table 1) plus what a modern run needs.

Every field is typed, ranged and documented. Unknown keys are rejected with the closest valid name,
and everything is checked before any environment is built. Epochs are the report's: `steps`
environment steps each; schedules (noise decay, noise threshold, learning-rate milestones) count them.

The keys form one flat namespace (a `params.json`, a run's `config.json` and `--set key=value` name them so), declared
in groups, one class each, that `RunConfig` combines: the report's Table 1 first, as the report names them, then the
rest by what they are for. Each group says which algorithms read its keys (a key that differs says so itself) and
whether they are advanced levers, which a preset sets where a recipe needs them; `docs/config.md` is written from them
(`python -m arise.config_reference > docs/config.md`).
"""

from __future__ import annotations

import difflib
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from arise.durable import write_atomically
from arise.errors import ConfigError

PRESET_PACKAGE = "arise.presets"
DEFAULT_PRESET = "ddpg/pendulum"
OFF_POLICY = ("ddpg", "td3", "sac", "tqc", "crossq")  # learn from a replay memory, one env step at a time
ON_POLICY = ("ppo", "trpo")  # learn from rollouts of the current policy over vector envs
ALGORITHMS = OFF_POLICY + ON_POLICY
ALGORITHM_NAMES = {"ddpg": "DDPG", "td3": "TD3", "sac": "SAC", "tqc": "TQC", "crossq": "CrossQ", "ppo": "PPO",
                   "trpo": "TRPO"}


_UNSET: Any = object()


def only(*algorithms: str, without: Any = _UNSET, advanced: bool | None = None) -> dict[str, Any]:
    """A key's own marks, where they are not its group's: the algorithms that read it and, where that is not the key's
    default, what the others do without it (SAC has no batch norm: `actor_batch_norm: false` in its preset says what
    it does and is no slip). `advanced` overrides the group's. Stored as the field's
    json_schema_extra, so the JSON schema carries them too."""
    marks: dict[str, Any] = {"read_by": list(algorithms or ALGORITHMS)}
    if without is not _UNSET:
        marks["without_it"] = without
    if advanced is not None:
        marks["advanced"] = advanced
    return marks


class Group(BaseModel):
    """A set of config keys for one purpose. TITLE names it, READ_BY says which algorithms read its keys, ADVANCED
    whether they are levers beyond the common run (a recipe's preset sets them)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)
    TITLE: ClassVar[str] = ""
    READ_BY: ClassVar[tuple[str, ...]] = ALGORITHMS
    ADVANCED: ClassVar[bool] = False


class Table1Keys(Group):
    """§3.3.1 of the report (its `params.json`), key for key; its values are the defaults, but device and plot default
    to what runs anywhere (cpu, every writer). A key that only some algorithms read says so."""

    TITLE = "The report's Table 1"

    device: Literal["cpu", "gpu", "cuda", "auto"] = Field(
        "cpu", description="Where the networks run. 'gpu' is the report's spelling of 'cuda'.")
    plot: Literal["tensorboard", "tensorflow", "matplotlib", "all", "none"] = Field(
        "all", description="Where metrics go besides the CSV: TensorBoard ('tensorflow' is the "
        "report's spelling), a matplotlib PNG at the end, both ('all') or neither.")
    render: bool = Field(False, description="Record a video of one evaluation episode at the end "
                         "(never the training env: Roboschool broke when rendering it).")
    reset: bool = Field(True, description="Reset the environment when an epoch ends, so episodes "
                        "last at most `steps` actions as in the report. Episodes always end at a "
                        "fall (termination) and at the env's time limit (and only so for PPO and TRPO).",
                        json_schema_extra=only(*OFF_POLICY, without=False))
    train: bool = Field(True, description="Train the agent; false evaluates it (with load_weights).")
    load_weights: bool = Field(False, description="Start from the checkpoint at `weights_path`.")
    epochs: int = Field(10000, ge=1, description="Number of epochs.")
    steps: int = Field(100, ge=1, description="Environment steps (actions) in one epoch. For PPO and TRPO an "
                       "epoch is one rollout, these steps shared among n_envs envs (RL Zoo's n_steps x n_envs), "
                       "then its update.")
    batch_size: int = Field(64, ge=1, description="Transitions sampled from memory per update; for PPO the "
                            "minibatch of each gradient step, for TRPO of each value-net step (at most a rollout).")
    warm_up: int = Field(64, ge=0, description="Environment steps before the first update.",
                         json_schema_extra=only(*OFF_POLICY))
    actor_layers: list[int] = Field([400, 300], min_length=1, description="Actor hidden sizes.")
    critic_layers: list[int] = Field([400, 300], min_length=1, description="Critic hidden sizes; DDPG's action "
                                     "enters before the last one (so it needs two), TD3's and SAC's with the state; "
                                     "PPO's and TRPO's critic is the value net V(s).")
    actor_batch_norm: bool = Field(True, description="Batch norm after each actor hidden layer (TD3 and SAC have "
                                   "none).", json_schema_extra=only("ddpg", without=False))
    critic_batch_norm: bool = Field(True, description="Batch norm after the critic's state layers (TD3 and SAC have "
                                    "none).", json_schema_extra=only("ddpg", without=False))
    actor_learning_rate: float = Field(1e-4, gt=0, le=1, description="Adam step size, actor (PPO: the policy "
                                       "and its log-std; TRPO's policy steps by its KL bound instead).",
                                       json_schema_extra=only(*OFF_POLICY, "ppo"))
    critic_learning_rate: float = Field(1e-3, gt=0, le=1, description="Adam step size, critic (PPO and TRPO: the "
                                        "value net; RL Zoo's one learning_rate is both of PPO's).")
    gamma: float = Field(0.99, ge=0, le=1, description="Discount factor.")
    dropout: float = Field(0.0, ge=0, lt=1, description="Dropout probability after hidden layers.",
                           json_schema_extra=only("ddpg"))
    epsilon_greedy: bool = Field(False, description="Explore epsilon-greedily (uniform random "
                                 "action with probability epsilon) instead of adding noise.",
                                 json_schema_extra=only("ddpg"))
    noise_threshold: int = Field(500, ge=0, description="Epoch from which no noise is added.",
                                 json_schema_extra=only("ddpg", "td3"))
    noise_decay: float = Field(0.99, ge=0, description="Noise decay: the factor per epoch "
                               "(power form) or alpha in exp(-alpha*epoch) (exponential form).",
                               json_schema_extra=only("ddpg", "td3"))
    reward_multiply: float = Field(1.0, gt=0, description="Rewards are multiplied by this before "
                                   "they are stored (logged rewards stay raw).")
    sigma: float = Field(0.2, ge=0, description="Noise scale: OU sigma, or Gaussian std.",
                         json_schema_extra=only("ddpg", "td3"))
    tau: float = Field(0.001, gt=0, le=1, description="Soft target update rate (CrossQ has no target networks).",
                       json_schema_extra=only("ddpg", "td3", "sac", "tqc"))
    theta: float = Field(0.15, ge=0, description="OU mean reversion rate.", json_schema_extra=only("ddpg"))

    @field_validator("actor_layers", "critic_layers")
    @classmethod
    def _positive_layers(cls, layers: list[int]) -> list[int]:
        if any(size < 1 for size in layers):
            raise ValueError("every layer needs at least one unit")
        return layers


class RunKeys(Group):
    """What is trained, on what, from which seed."""

    TITLE = "The run"

    description: str = Field("", description="Free text: where a preset's values come from.")
    env: str = Field("humanoid", description="Short name (see `arise envs`) or any Gymnasium id.")
    seed: int = Field(0, ge=0, lt=2**32, description="Seeds every random source of the run.")
    algorithm: Literal["ddpg", "td3", "sac", "tqc", "crossq", "ppo", "trpo"] = Field(
        "ddpg", description="Learning algorithm: DDPG, TD3, SAC, TQC and CrossQ learn off-policy from a replay memory, "
        "PPO and TRPO on-policy from rollouts over vector envs.")
    max_hours: float = Field(0.0, ge=0, allow_inf_nan=False, description="A wall-clock budget for training, in "
                             "hours (time/elapsed_s, resumes included): the run ends with the first epoch past it, "
                             "evaluated and checkpointed as a last epoch is; 0: epochs alone decide. For comparing "
                             "algorithms of different speeds at equal time on one machine.")
    target_return: float | None = Field(None, allow_inf_nan=False, description="Stop at a return, as RL Zoo's "
                                        "stop on a reward threshold, with falls counted: training ends, after that "
                                        "epoch's checkpoint, once best.pt scores this and none of the episodes it was "
                                        "scored on fell (with best_check_episodes, its held-out episodes must have "
                                        "been played). A fall is an episode that ends before its time limit: on "
                                        "BipedalWalker, finishing the course is one, so it never stops there. null: "
                                        "epochs and max_hours alone decide.")


class ExplorationKeys(Group):
    """How the acting policy explores beyond Table 1's noise keys: DDPG's noise process and epsilon-greedy, the noise
    schedule DDPG and TD3 share (SAC explores by its own entropy), random warm-up for all."""

    TITLE = "Exploration"
    READ_BY = ("ddpg", "td3")
    ADVANCED = True

    noise_type: Literal["ou", "gaussian"] = Field(
        "ou", description="Exploration noise process (TD3's is always Gaussian).",
        json_schema_extra=only("ddpg", without="gaussian"))
    noise_decay_form: Literal["power", "exponential"] = Field(
        "power", description="power: scale*noise_decay**epoch; exponential: scale*exp(-noise_decay"
        "*epoch) (the report's eq. 6).")
    initial_noise_scale: float = Field(1.0, ge=0, description="Noise scale at epoch 0, relative "
                                       "to the action range (2 for actions in [-1, 1]).")
    ou_dt: float = Field(1.0, gt=0, description="OU time step (the paper gives none; 1 is the "
                         "report's discrete form).", json_schema_extra=only("ddpg"))
    epsilon: float = Field(1.0, ge=0, le=1, description="Epsilon-greedy probability at epoch 0.",
                           json_schema_extra=only("ddpg"))
    epsilon_decay: float = Field(0.99, ge=0, le=1, description="Epsilon factor per epoch.",
                                 json_schema_extra=only("ddpg"))
    random_warm_up: bool = Field(False, description="Act uniformly at random during warm-up.",
                                 json_schema_extra=only(*OFF_POLICY))


class LearningKeys(Group):
    """The update beyond Table 1: longer returns, regularisation, initialisation, schedules, input scaling."""

    TITLE = "Learning"
    READ_BY = OFF_POLICY
    ADVANCED = True

    n_step: int = Field(1, ge=1, le=100, description="n-step returns: each update target sums up to n "
                        "discounted rewards before it bootstraps (1: the papers' one-step target).")
    critic_weight_decay: float = Field(0.0, ge=0, description="L2 weight decay on the critic's weight "
                                       "matrices (the paper uses 1e-2; the report none).")
    final_layer_init: float | None = Field(3e-3, gt=0, description="Output layers start U(-b, b): the "
                                           "paper's 3e-3; null uses the fan-in rule (PyTorch's default, SAC's).",
                                           json_schema_extra=only("ddpg", "td3", without=None))
    lr_decay_milestones: list[int] = Field(
        [], description="Epochs at which both learning rates are multiplied by lr_decay_factor "
        "(the report: 100, 300, 600, 1000, ...). Empty: no decay.")
    lr_decay_factor: float = Field(0.5, gt=0, le=1, description="Learning-rate decay factor.")
    obs_normalization: bool = Field(False, description="Normalise observations with running mean and "
                                    "std (saved in checkpoints); the memory keeps raw observations (PPO's and "
                                    "TRPO's rollouts keep them normalised as collected, as SB3's VecNormalize).",
                                    json_schema_extra=only(*ALGORITHMS))
    state_range: float | None = Field(None, gt=0, description="The report's state normalisation: "
                                      "(s + range/2) / range, e.g. 10 for states in [-5, 5].",
                                      json_schema_extra=only("ddpg"))
    action_range: float | None = Field(None, gt=0, description="The same for actions (2 for [-1, 1]).",
                                       json_schema_extra=only("ddpg"))

    @field_validator("lr_decay_milestones")
    @classmethod
    def _sorted_milestones(cls, milestones: list[int]) -> list[int]:
        if milestones != sorted(set(milestones)) or any(m < 1 for m in milestones):
            raise ValueError("milestones must be distinct positive epochs in increasing order")
        return milestones


class ReplayKeys(Group):
    """Its size, and proportional prioritised replay (Schaul et al. 2016) in place of uniform sampling."""

    TITLE = "Replay memory"
    READ_BY = OFF_POLICY
    ADVANCED = True

    buffer_size: int = Field(1_000_000, ge=1, description="Replay memory capacity.",
                             json_schema_extra=only(*OFF_POLICY, advanced=False))
    prioritized_replay: bool = Field(False, description="Proportional prioritised replay (Schaul et al. "
                                     "2016) instead of uniform sampling.")
    per_alpha: float = Field(0.6, ge=0, le=1, description="PER: how much prioritisation (0: uniform).")
    per_beta: float = Field(0.4, ge=0, le=1, description="PER: importance-weight exponent at the start, "
                            "annealed linearly to 1 over the run (its epochs x steps: a resume "
                            "that changes epochs re-times the rest of the anneal).")
    per_epsilon: float = Field(1e-6, gt=0, description="PER: added to |TD error| so no priority is 0.")


class TD3Keys(Group):
    """Fujimoto et al. 2018: delayed policy updates and target policy smoothing."""

    TITLE = "TD3"
    READ_BY = ("td3",)

    policy_delay: int = Field(2, ge=1, description="Critic updates per actor (and TD3's target) update.",
                              json_schema_extra=only("td3", "crossq"))
    target_noise: float = Field(0.2, ge=0, description="Std of the target policy smoothing noise.")
    target_noise_clip: float = Field(0.5, ge=0, description="The smoothing noise is clipped to +-this.")


class SACKeys(Group):
    """Haarnoja et al. 2018 (SAC: algorithms and applications): the entropy temperature, learnt."""

    TITLE = "SAC"
    READ_BY = ("sac", "tqc", "crossq")

    initial_alpha: float = Field(1.0, gt=0, description="Initial entropy temperature.")
    alpha_learning_rate: float = Field(3e-4, gt=0, le=1, description="Adam step size of log alpha.")
    target_entropy: float | None = Field(None, description="Target entropy (null: -act_dim).")


class TQCKeys(Group):
    """Kuznetsov et al. 2020: critics of return quantiles, their pooled targets truncated (sb3-contrib's defaults)."""

    TITLE = "TQC"
    READ_BY = ("tqc",)

    n_critics: int = Field(2, ge=1, le=10, description="Quantile critics (the paper's 5; sb3-contrib's and RL Zoo's "
                           "2, what a CPU affords).")
    n_quantiles: int = Field(25, ge=1, le=200, description="Quantiles each critic learns.")
    top_quantiles_to_drop: int = Field(2, ge=0, description="Of each critic's quantiles, how many of the pooled "
                                       "targets' highest are dropped (n_critics x this in all): the overestimation "
                                       "control.")


class OnPolicyKeys(Group):
    """What PPO and TRPO share: rollouts over several envs, generalised advantage estimation (Schulman et al. 2016),
    a Gaussian policy with a state-independent log-std, its networks' activation and init, reward scaling. Their
    defaults are Stable-Baselines3's (sb3-contrib's for TRPO), whose names they keep."""

    TITLE = "On-policy rollouts"
    READ_BY = ON_POLICY

    n_envs: int = Field(1, ge=1, le=256, description="Envs stepped side by side (Gymnasium vector envs, each seeded "
                        "seed + its index); an epoch's `steps` are shared among them, steps / n_envs each.")
    vector_env: Literal["sync", "async"] = Field(
        "sync", description="sync: the envs step one after another in this process; async: each in a process of "
        "its own (Gymnasium's AsyncVectorEnv), which on 2 cores collected at half the rate (benchmarks/"
        "vector_envs.py: Walker2d x4 2,291 against 1,048 steps/s, BipedalWalker x8 3,716 against 1,941).")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE's lambda: 0 gives one-step TD advantages, 1 "
                              "the discounted return minus the value.")
    normalize_reward: bool = Field(False, description="Divide rewards by the running std of each env's discounted "
                                   "return, clipped to +-10, as SB3's VecNormalize (RL Zoo's `normalize: true` is "
                                   "this with obs_normalization); its statistics are saved in checkpoints.")
    log_std_init: float = Field(0.0, ge=-20, le=2, description="The policy's log standard deviation at the start "
                                "(learnt, the same in every state).")
    ortho_init: bool = Field(True, description="Orthogonal initial weights (gain sqrt(2) in hidden layers, 0.01 "
                             "for the action mean, 1 for the value) and zero biases, as SB3 after the PPO authors' "
                             "code; false: PyTorch's fan-in rule.")
    activation: Literal["tanh", "relu"] = Field("tanh", description="Hidden-layer activation of the policy and value "
                                                "nets.")


class PPOKeys(Group):
    """Schulman et al. 2017: the clipped surrogate, several passes of minibatches over each rollout."""

    TITLE = "PPO"
    READ_BY = ("ppo",)

    n_epochs: int = Field(10, ge=1, le=1000, description="Passes over each rollout, in minibatches of batch_size "
                          "(not the run's epochs).")
    clip_range: float = Field(0.2, gt=0, lt=1, description="epsilon of the clipped surrogate: the probability ratio "
                              "counts within [1 - epsilon, 1 + epsilon].")
    ent_coef: float = Field(0.0, ge=0, description="Weight of the entropy bonus in the loss.")
    vf_coef: float = Field(0.5, ge=0, description="Weight of the value loss in the loss.")
    max_grad_norm: float = Field(0.5, gt=0, description="Gradients are rescaled to at most this global norm.")


class TRPOKeys(Group):
    """Schulman et al. 2015: a natural-gradient step by conjugate gradient, within a KL trust region."""

    TITLE = "TRPO"
    READ_BY = ("trpo",)

    max_kl: float = Field(0.01, gt=0, description="The trust region: a step's mean KL divergence of the new "
                          "policy from the rollout's at most this (sb3-contrib's target_kl).")
    cg_iterations: int = Field(15, ge=1, le=1000, description="Conjugate-gradient iterations of the natural-gradient "
                               "solve (sb3-contrib's cg_max_steps).")
    cg_damping: float = Field(0.1, ge=0, description="Added to the Fisher-vector products (F + damping I), which "
                              "keeps the solve well posed.")
    line_search_steps: int = Field(10, ge=1, le=100, description="Backtracking steps before the update is given up.")
    line_search_shrink: float = Field(0.8, gt=0, lt=1, description="Each backtracking step scales the step by this.")
    value_iterations: int = Field(10, ge=1, le=1000, description="Passes of the value net's Adam regression over each "
                                  "rollout, in minibatches of batch_size (sb3-contrib's n_critic_updates).")


class BodyKeys(Group):
    """The levers that made the humanoids walk (the walk/ presets set them): a left-right mirror of the body in the
    memory and in the policy's loss, and a training-only weighting of the body's reward and its posture."""

    TITLE = "Body levers"
    READ_BY = OFF_POLICY
    ADVANCED = True

    mirror_augmentation: bool = Field(False, description="Mirror half of every sampled batch across the body's "
                                      "sagittal plane (left and right trade places; humanoid, humanoid-mujoco, "
                                      "walker2d), so a right step teaches the left one too and symmetric gaits are "
                                      "favoured (Abdolhosseini et al. 2019); ~0.2 ms an update. Turned on by a "
                                      "resume of a trained humanoid, the critics' loss rose 4.7x within an epoch "
                                      "(the mirrored states were new to them): resume so with critic_loss_limit=0 "
                                      "(docs/results.md).")
    symmetry_loss: float = Field(0.0, ge=0, description="Weight of a loss on the policy's asymmetry, "
                                 "mean |mu(s) - M mu(Ms)|^2 with M the body's left-right mirror (Yu, Turk & Liu "
                                 "2018; the bodies of mirror_augmentation), so that its walk steps alike with "
                                 "either leg; logged as train/symmetry_error. 0: none.", json_schema_extra=only("sac"))
    reward_weights: dict[str, float] = Field(
        {}, description="Training-only weights of the body's reward components (the names its "
        "episodes.csv logs as reward_NAME, which arise envs lists, e.g. {\"progress\": 2} on humanoid): the "
        "stored reward becomes the env's plus (weight - 1) x that component; unnamed components keep weight 1. "
        "Evaluations and logged returns stay the env's own. A resume may change them: the replay memory keeps "
        "each step's components, so its stored rewards take the new weights too.")
    upright_weight: float = Field(0.0, ge=0, allow_inf_nan=False, description="A training-only posture term for a "
                                  "body with a torso (the humanoids, walker2d): the stored reward adds this times "
                                  "cos(tilt) - 1, the torso's tilt from vertical (0 upright, -0.06 at 20 degrees, "
                                  "-0.5 at 60). Evaluations score the env's own reward. A resume may change it "
                                  "(the memory keeps each step's tilt).")

    @field_validator("reward_weights", mode="before")
    @classmethod
    def _numeric_weights(cls, weights: Any) -> Any:
        if isinstance(weights, dict):
            for name, weight in weights.items():
                if isinstance(weight, bool) or not isinstance(weight, int | float) or not math.isfinite(weight):
                    raise ValueError(f"{name}: a weight is a finite number, got {json.dumps(weight)}")
        return weights


class EvaluationKeys(Group):
    """When the agent is evaluated and checkpointed, what a checkpoint keeps, and where load_weights reads."""

    TITLE = "Evaluation and checkpoints"

    eval_interval: int = Field(10, ge=0, description="Epochs between evaluations (0: only at the end).")
    eval_episodes: int = Field(10, ge=1, description="Deterministic episodes per evaluation.")
    best_check_episodes: int = Field(0, ge=0, description="Held-out episodes (the seeds after the evaluation's) "
                                     "that an evaluation beating best.pt plays too; best.pt is then the policy with "
                                     "the highest mean over both, so that it is not chosen on the luck of one seed "
                                     "set. 0: chosen on the evaluation alone.")
    best_max_falls: int | None = Field(None, ge=0, description="Falls first in best.pt's choice: a policy that fell "
                                       "in at most this many of the episodes it is scored on (the evaluation's and "
                                       "held-out ones) beats one that fell in more, whatever their means; the mean "
                                       "decides between two on the same side. null: the mean alone decides.")
    checkpoint_interval: int = Field(10, ge=1, description="Epochs between checkpoints.")
    save_buffer: bool = Field(False, description="Store the replay memory with each latest checkpoint (in "
                              "checkpoints/memory.pt), so that --resume continues exactly (large: 2 x obs_dim x "
                              "buffer size floats; raise checkpoint_interval for big memories).",
                              json_schema_extra=only(*OFF_POLICY))
    keep_policies: bool = Field(False, description="Write the acting part of the agent at every evaluation to "
                                "checkpoints/policies/step-<N>.pt (a policy file, 0.35-0.7 MB for a humanoid), so that "
                                "any evaluated policy can be exported later, not only best.pt's.")
    weights_path: str | None = Field(None, description="Checkpoint file or run directory to load.")


class RuntimeKeys(Group):
    """How fast and how safely the run goes: torch's threads, the env's child process, bf16 products, and when a
    failing run stops."""

    TITLE = "Runtime and safety"
    ADVANCED = True

    threads: int = Field(0, ge=0, description="Torch CPU threads. 0: chosen as the run starts, 1 unless the "
                         "machine has idle cores for more (at most 4): a second thread beside a busy core crawls "
                         "(DDPG on Pendulum: 70 steps/s against 301 with one). Another count may round floats "
                         "differently: set it where runs must repeat bit for bit on other machines.")
    env_process: bool = Field(False, description="Step the training env in a child process while the learner "
                              "updates, so that on two cores the simulator's step hides behind the update; "
                              "each action then comes from the policy one update behind (the last step of an "
                              "epoch waits for its update). Evaluations stay in this process. The child "
                              "builds the env by name; an id your own code registered at run time goes along "
                              "as its registration, unless its entry point is a callable (register it as a "
                              "'module:Class' string).", json_schema_extra=only(*OFF_POLICY))
    precision: Literal["fp32", "bf16", "auto"] = Field(
        "fp32", description="bf16: hidden layers multiply in bfloat16 during updates (AMX / AVX-512 BF16 CPUs: "
        "~3x faster matrix products); weights, optimiser, batch-norm statistics, output layers, losses and acting "
        "stay float32. auto: bf16 where the run's device is a CPU with those units (and DDPG has no dropout), "
        "fp32 elsewhere; the run's config.json records the choice, which its resume keeps.",
        json_schema_extra=only(*OFF_POLICY))
    critic_loss_limit: float = Field(0.0, ge=0, description="Stop the run when an epoch's mean critic loss exceeds "
                                     "this many times the median of the previous (up to 50) epochs' (from 10 on; "
                                     "counted afresh after a resume without the replay memory), before the "
                                     "diverging agent overwrites the last checkpoint; 0: never. Healthy SAC "
                                     "humanoid runs stayed under 2.3x; every "
                                     "divergence seen passed 4x within ~1-13 epochs of 3x (docs/results.md).",
                                     json_schema_extra=only(*OFF_POLICY))
    max_nonfinite: int = Field(10, ge=0, description="NaN/inf observations or rewards tolerated (each "
                               "dropped, the env reset) before the run stops.")

    @field_validator("critic_loss_limit")
    @classmethod
    def _limit_above_one(cls, limit: float) -> float:
        if 0 < limit <= 1:
            raise ValueError("a multiple of the recent median critic loss: 0 (off) or above 1, e.g. 4")
        return limit


# The groups in reading order: config.json, --help-config and docs/config.md list them so
GROUPS: tuple[type[Group], ...] = (Table1Keys, RunKeys, ExplorationKeys, LearningKeys, ReplayKeys, TD3Keys, SACKeys,
                                   TQCKeys, OnPolicyKeys, PPOKeys, TRPOKeys, BodyKeys, EvaluationKeys, RuntimeKeys)


class RunConfig(RuntimeKeys, EvaluationKeys, BodyKeys, TRPOKeys, PPOKeys, OnPolicyKeys, TQCKeys, SACKeys, TD3Keys,
                ReplayKeys, LearningKeys, ExplorationKeys, RunKeys, Table1Keys):
    """One training run: every group's keys in one flat namespace. The groups are listed last to first because
    pydantic puts the last base's fields first: Table 1 leads, as in GROUPS. Field names follow the report's Table 1
    where it has them."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, values: Any) -> Any:
        """pydantic would read true as 1 for an int or float key (or list element); a boolean there
        is a slip."""
        numeric = (int, float, int | None, float | None, list[int], list[float])
        if isinstance(values, dict):
            for key, value in values.items():
                field = cls.model_fields.get(key)
                if field is None or field.annotation not in numeric:
                    continue
                if isinstance(value, bool) or (isinstance(value, list) and any(isinstance(v, bool) for v in value)):
                    raise ValueError(f"{key}: expects numbers, got {json.dumps(value)}")
        return values

    @model_validator(mode="after")
    def _consistent(self) -> RunConfig:
        if self.algorithm == "ddpg" and len(self.critic_layers) < 2:
            raise ValueError("critic_layers: DDPG's critic needs two hidden layers at least (its action enters "
                             f"before the last one), got {self.critic_layers}")
        if self.algorithm == "ddpg" and self.batch_size < 2 and (self.actor_batch_norm or self.critic_batch_norm):
            raise ValueError("batch norm needs batch_size >= 2 (one transition has no batch statistics); "
                             "raise batch_size or set actor_batch_norm and critic_batch_norm false")
        if self.algorithm != "ddpg" and (self.state_range is not None or self.action_range is not None):
            raise ValueError(f"state_range and action_range are the report's DDPG normalisation; {self.algorithm} "
                             "does not undo it when acting: remove them (obs_normalization is its way)")
        if self.obs_normalization and self.state_range is not None:  # two rescalings, applied in other orders
            raise ValueError("obs_normalization and state_range both rescale observations, and acting and "
                             "learning would apply them in different orders: keep one (state_range: null)")
        if self.mirror_augmentation and (self.state_range is not None or self.action_range is not None):
            raise ValueError("mirror_augmentation flips signs, and the memory's range-normalised states and actions "
                             "(state_range, action_range) are not centred on 0: set both null (obs_normalization "
                             "rescales where the mirror holds)")
        if self.algorithm in ON_POLICY and self.steps % self.n_envs:
            raise ValueError(f"steps ({self.steps}) is an epoch's rollout over all n_envs envs: it must be a multiple "
                             f"of n_envs ({self.n_envs}), e.g. {self.n_envs * max(1, self.steps // self.n_envs)}")
        if self.algorithm == "ppo" and self.batch_size < 2:
            raise ValueError("PPO normalises advantages over each minibatch: batch_size must be at least 2")
        if self.algorithm in OFF_POLICY and self.batch_size > self.buffer_size:
            raise ValueError(f"batch_size ({self.batch_size}) is bigger than buffer_size "
                             f"({self.buffer_size}); lower batch_size or raise buffer_size")
        if self.load_weights and not self.weights_path:
            raise ValueError("load_weights is true but weights_path is empty; set weights_path "
                             "to a checkpoint file or run directory")
        if not self.train and not self.load_weights:
            raise ValueError("train is false but load_weights is false: there is nothing to "
                             "evaluate; set load_weights and weights_path")
        if self.algorithm == "tqc" and self.top_quantiles_to_drop >= self.n_quantiles:
            raise ValueError(f"top_quantiles_to_drop ({self.top_quantiles_to_drop}) leaves none of a critic's "
                             f"{self.n_quantiles} quantiles; drop fewer than n_quantiles")
        if self.low_precision and self.algorithm == "ddpg" and self.dropout > 0:
            raise ValueError("precision bf16 runs DDPG's hand-derived update, which has no dropout; set dropout 0 "
                             "or precision fp32")
        return self

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps

    @property
    def torch_device(self) -> str:
        return {"gpu": "cuda"}.get(self.device, self.device)

    @property
    def low_precision(self) -> bool:
        """Whether updates run their hidden layers on bfloat16 copies of the weights (precision bf16)."""
        return self.precision == "bf16"

    @property
    def trains_symmetry_loss(self) -> bool:
        """Only SAC reads symmetry_loss (READ_ONLY_BY): elsewhere it asks for no mirror and logs nothing."""
        return self.algorithm in READ_ONLY_BY["symmetry_loss"] and self.symmetry_loss > 0


def _marks(key: str) -> dict[str, Any]:
    extra = RunConfig.model_fields[key].json_schema_extra
    return extra if isinstance(extra, dict) else {}


def group_of(key: str) -> type[Group]:
    """The group that declares a config key."""
    return next(group for group in GROUPS if key in group.model_fields)


def read_by(key: str) -> tuple[str, ...]:
    """The algorithms that read a config key: its own mark, else its group's."""
    return tuple(_marks(key).get("read_by", group_of(key).READ_BY))


def is_advanced(key: str) -> bool:
    """Whether a key is an advanced lever (its own mark, else its group's)."""
    return bool(_marks(key).get("advanced", group_of(key).ADVANCED))


# Keys only some algorithms read, from the groups' and the keys' marks
READ_ONLY_BY: dict[str, tuple[str, ...]] = {key: read_by(key) for key in RunConfig.model_fields
                                            if read_by(key) != ALGORITHMS}
# What the algorithms that do not read a key do anyway, where that is not the key's default (the report's DDPG):
# the other algorithms' presets say so, and saying so is no slip
_WITHOUT_IT = {key: _marks(key)["without_it"] for key in RunConfig.model_fields if "without_it" in _marks(key)}


def ignored_keys(config: RunConfig) -> list[str]:
    """Keys the config sets to something its algorithm never does (a slip: a TD3 setting in a SAC config, batch
    norm asked of SAC, do nothing)."""
    given = sorted(config.model_fields_set & READ_ONLY_BY.keys())
    return [key for key in given if config.algorithm not in READ_ONLY_BY[key]
            and getattr(config, key) != _WITHOUT_IT.get(key, RunConfig.model_fields[key].default)]



def _closest(name: str) -> str:
    match = difflib.get_close_matches(name, list(RunConfig.model_fields), n=1, cutoff=0.5)
    return f"; did you mean '{match[0]}'?" if match else "; see `arise train --help-config`"


def _one_line(error: ValidationError, source: str, from_set: frozenset[str]) -> str:
    """Every problem on one line, each named where it came from: the file, or `--set` for an override."""
    parts, all_from_set, whole_config = [], True, False
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"])
        by_set = bool(item["loc"]) and item["loc"][0] in from_set
        all_from_set &= by_set
        label = f"--set {where}" if by_set else where
        if item["type"] == "extra_forbidden":
            unknown = f"--set {where}: unknown key" if by_set else f"unknown key '{where}'"
            parts.append(unknown + _closest(str(item["loc"][0])))
        elif where:
            parts.append(f"{label}: {item['msg']} (got {item['input']!r})")
        else:  # a rule over several keys (or the whole config): the overrides are part of it
            whole_config = True
            parts.append(item["msg"].removeprefix("Value error, "))
    if all_from_set:
        return "; ".join(parts)
    overrides = f" with --set {', '.join(sorted(from_set))}" if whole_config and from_set else ""
    return f"{source}{overrides}: " + "; ".join(parts)


# Keys arise no longer has, each with the value that does what arise does now without it. A stored config (a run's
# config.json, a checkpoint's, a policy file's) that holds one at that value loads as it is; at another value it
# did something arise no longer does, and `retired_in_effect` names it.
RETIRED_KEYS: dict[str, Any] = {
    "resume_anchor": 0.0, "resume_anchor_tau": 1e-4, "resume_anchor_updates": None,  # a memory-less resume's pull
    "resume_conservatism": 0.0, "critic_conservatism": 0.0,  # CQL's gap in SAC's critic loss
    "training_episode_limit": 0,  # a time limit on training episodes shorter than the env's
    "clip_range_vf": None,  # PPO's value clipping (SB3's)
    "resume_refill": 0,  # a memory-less resume's refill beyond warm_up
}
# ... except where the value only mattered in a memory-less resume, which a run that saved its memory never made
ONLY_IN_MEMORYLESS_RESUME = {"resume_anchor", "resume_anchor_tau", "resume_anchor_updates", "resume_conservatism",
                             "resume_refill"}


def without_retired(values: dict[str, Any]) -> dict[str, Any]:
    """A stored config's values without the keys arise no longer has."""
    return {key: value for key, value in values.items() if key not in RETIRED_KEYS}


def retired_in_effect(values: dict[str, Any]) -> list[str]:
    """The retired keys a stored config sets to a value that changed what its run learnt, as 'key=value'."""
    return [f"{key}={json.dumps(values[key])}" for key in sorted(set(values) & RETIRED_KEYS.keys())
            if key not in ONLY_IN_MEMORYLESS_RESUME and values[key] != RETIRED_KEYS[key]]


def validate(values: dict[str, Any], source: str = "config", from_set: frozenset[str] = frozenset()) -> RunConfig:
    """Build a RunConfig from plain values; any problem becomes one ConfigError line. `from_set` names
    the keys that came from `--set`, so their errors name the override rather than `source`."""
    try:
        return RunConfig(**values)
    except ValidationError as error:
        raise ConfigError(_one_line(error, source, from_set)) from None


BUNDLED_FOLDERS = {"study": "studies", "search": "search"}  # beside the run presets' algorithm folders


def preset_names(kind: str = "config") -> list[str]:
    """The bundled files of a kind: run presets (`ddpg/pendulum`), studies or searches."""
    root = resources.files(PRESET_PACKAGE)
    names = []
    for folder in root.iterdir():
        wanted = folder.name == BUNDLED_FOLDERS[kind] if kind in BUNDLED_FOLDERS else (
            folder.name not in BUNDLED_FOLDERS.values())
        if folder.is_dir() and wanted:
            names += [f"{folder.name}/{f.name[:-5]}" for f in folder.iterdir() if f.name.endswith(".json")]
    return sorted(names)


def _bundled(path: Path) -> Any:
    return resources.files(PRESET_PACKAGE).joinpath(f"{path.as_posix().removesuffix('.json')}.json")


def is_preset(path: str | Path) -> bool:
    """Whether `path` names a bundled file (`ddpg/pendulum`) rather than a file on disk, as read_json reads it."""
    return not Path(path).exists() and _bundled(Path(path)).is_file()


def read_json(path: str | Path, kind: str = "config", keys: set[str] | None = None) -> dict[str, Any]:
    """Read a config file, or a preset by name (`ddpg/pendulum`); `kind` ("config", "study" or
    "search") names the file in errors and which bundled ones to suggest. With `keys` (a study's or a
    search's), any other key is refused, and a run's config given in its place is named as one."""
    path = Path(path)
    if not path.exists():
        preset = _bundled(path)
        if not preset.is_file():
            names = preset_names(kind)
            close = difflib.get_close_matches(path.as_posix().removesuffix(".json"), names, n=1, cutoff=0.6)
            if close:
                raise ConfigError(f"{kind} '{path}' not found; did you mean '{close[0]}'?")
            bundled = "a preset" if kind == "config" else f"a bundled {kind}"
            raise ConfigError(f"{kind} '{path}' not found: give a JSON file or {bundled} ({', '.join(names)})")
        text, source = preset.read_text(), f"preset {path}"
    elif path.is_dir():
        hint = f" (to continue that run: arise train --resume {path})" if (path / "config.json").is_file() else ""
        raise ConfigError(f"{kind} '{path}' is a directory: give a JSON file{hint}")
    else:
        try:
            text, source = path.read_text(encoding="utf-8"), str(path)
        except UnicodeDecodeError:
            raise ConfigError(f"{kind} '{path}' is not a UTF-8 text file: give a JSON {kind} file") from None
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise ConfigError(f"{source} is not valid JSON: {error.msg} at line {error.lineno} "
                          f"column {error.colno}") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{source} must hold a JSON object of {kind} keys")
    unknown = set(values) - keys if keys is not None else set()
    if {"algorithm", "env"} & unknown:  # a run's config: what `arise train` takes
        raise ConfigError(f"{path} is a run config, not a {kind}: arise train {path}; a {kind} has {sorted(keys)}")
    if unknown:
        raise ConfigError(f"{path}: unknown {kind} keys {sorted(unknown)}; a {kind} has {sorted(keys)}")
    return values


def differing_keys(a: RunConfig, b: RunConfig, ignore: set[str]) -> set[str]:
    """The config keys, outside `ignore`, that two configs set to different values."""
    return {key for key in set(RunConfig.model_fields) - ignore if getattr(a, key) != getattr(b, key)}


def base_with_set(spec: dict[str, Any], source: str | Path) -> dict[str, Any]:
    """A study's or a search's run config: its 'base' (a preset or config file) with its 'set' (a JSON object,
    checked by the caller) over it."""
    base = spec["base"]
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{source}: 'base' must name a preset or config file, e.g. \"ddpg/pendulum\" "
                          f"(got {base!r})")
    return {**read_json(base), **spec.get("set", {})}


def is_whole_number(value: Any) -> bool:
    """An int read from JSON or a checkpoint, and not a bool (which Python counts as an int)."""
    return isinstance(value, int) and not isinstance(value, bool)


def check_plain_name(name: Any, source: str) -> str:
    """A study's or search's name becomes a directory under runs/: it must stay there."""
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", ".."):
        raise ConfigError(f"{source}: name must be a plain directory name, e.g. \"batch-size\" (got {name!r})")
    return name


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """`key=value` pairs from the command line; values are JSON where they parse, else strings."""
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set '{pair}' is not key=value, e.g. --set tau=0.005")
        try:
            overrides[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            overrides[key.strip()] = raw
    return overrides


def load(path: str | Path | dict[str, Any] | None = None, overrides: list[str] | None = None,
         source: str = "config values") -> RunConfig:
    """Read a config (a preset name, a JSON file, or a dict of its keys, named `source` in errors; the default
    preset when None), apply `--set` overrides ("key=value" strings), validate."""
    if isinstance(path, dict):
        values = dict(path)
    elif isinstance(path, str | Path) and not str(path).strip():
        raise ConfigError("the config path is empty: give a preset name or a JSON file (None for the default preset)")
    elif path is None or isinstance(path, str | Path):
        values, source = read_json(path or DEFAULT_PRESET), str(path or f"preset {DEFAULT_PRESET}")
        if retired := retired_in_effect(values):  # a run's config.json from an older arise
            raise ConfigError(f"'{source}' sets {', '.join(retired)}, which arise no longer has: remove that key to "
                              "train without it")
        values = without_retired(values)
    else:
        raise ConfigError(f"a config is a preset name, a JSON file or a dict of config keys (got {path!r})")
    if isinstance(overrides, str | dict) or not all(isinstance(pair, str) for pair in overrides or []):
        raise ConfigError(f"overrides are a list of 'key=value' strings (got {overrides!r})")
    from_set = parse_overrides(overrides or [])
    values.update(from_set)
    return validate(values, source=source, from_set=frozenset(from_set))


def dump(config: RunConfig, path: Path) -> None:
    """Rewritten on every resume, and a resume reads it first: a kill while it is written must not damage it."""
    text = json.dumps(config.model_dump(), indent=2) + "\n"
    write_atomically(path, lambda handle: handle.write(text.encode("utf-8")))
