"""PPO training configuration: one typed dataclass, two named presets (``cpu``, ``paper``).

Every field is a command-line flag of ``vitas train`` (via tyro; the field docstrings are the
``--help`` text). ``--preset NAME`` picks the defaults the other flags then override::

  vitas train                                  # cpu preset, insertion-easy, ViTaS
  vitas train --preset paper --task insertion  # the released code's PPO settings
  vitas train --num-envs 4 --method-options k=5 tau=0.1 --env-options noise=0.05

``parse_config(argv)`` parses ``vitas train``'s flags into a TrainConfig; ``ResumeArgs`` are the
flags of ``vitas train --resume RUN_DIR`` (``parse_resume``), the same names where they mean the
same (``--total-steps``, ``--device``, ``--eval-episodes``, ``--progress/--no-progress``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from vitas.config import (
    check_choice,
    config_from_dict,
    config_to_dict,
    format_value,
    parse_cli,
    parse_kv,
)
from vitas.envs.registry import pinned_options, task_info
from vitas.methods.registry import pinned_method_options, preset_options, preset_train_options
from vitas.spec import ObsSpec

PRESET_NAMES = ("cpu", "paper")


@dataclass
class TrainConfig:
    """Train a policy with PPO on a tactile task (ViTaS representation by default).

    The field defaults are the ``cpu`` preset (``TrainConfig() == preset_config("cpu")``).
    """

    REMOVED_FIELDS: ClassVar[dict[str, tuple[Any, str]]] = {
        "encoder_epochs": (
            0,
            (
                "the heads-only PPO epochs, taken out on 2026-12-20 after they stayed "
                "on the plateau; 0 meant every epoch runs the method"
            ),
        ),
    }

    # --- what to train ---------------------------------------------------------------------
    task: str = "insertion-easy"
    """task name (``vitas envs`` lists them)"""
    method: str = "vitas"
    """representation method (``vitas methods`` lists them)"""
    seed: int = 1
    """random seed (torch, numpy, python, environments)"""
    total_steps: int = 150_000
    """total environment steps (summed over the vectorised environments)"""
    run_dir: str | None = None
    """run folder; default: <runs-root>/<task>__<method>__s<seed>__<UTC time>"""
    runs_root: str = "runs"
    """parent folder of default run folders"""
    preset: Literal["cpu", "paper"] = "cpu"
    """named defaults: 'cpu' (tuned for 2-core CPUs) or 'paper' (the released code's PPO)"""

    # --- environments ----------------------------------------------------------------------
    num_envs: int = 8
    """number of parallel environments"""
    num_steps: int = 128
    """rollout length per environment per update (rollout = num_envs x num_steps samples)"""
    frame_stack: int = 4
    """stacked observation frames"""
    vector: Literal["sync", "async"] = "sync"
    """'sync': all environments in this process; 'async': one subprocess per environment"""
    env_options: tuple[str, ...] = ()
    """task options as key=value (e.g. noise=0.05 image_size=64)"""

    # --- PPO -------------------------------------------------------------------------------
    minibatch_size: int = 128
    """samples per minibatch (one encoder forward + one optimizer step each)"""
    update_epochs: int = 8
    """passes over each rollout (cpu preset 8: with 4 the main job stayed on its 20-45%
    plateau past 60k steps on every seed tried, with 8 it left it by ~45-55k; docs/training.md)"""
    learning_rate: float = 3e-4
    """Adam learning rate (encoders, auxiliary heads and actor-critic share one optimizer)"""
    anneal_lr: bool = False
    """linearly anneal the learning rate to 0 over total_steps"""
    adam_eps: float = 1e-5
    """Adam epsilon"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_coef: float = 0.2
    """surrogate clipping coefficient epsilon"""
    clip_vloss: bool = True
    """clip the value loss around the rollout's values (cleanrl/PPO2 style); False: plain MSE
    (the paper preset: the released code's SB3 PPO has clip_range_vf=None)"""
    ent_coef: float = 0.0
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient-norm clip"""
    grad_clip: Literal["per_module", "global"] = "per_module"
    """'per_module': clip the method's and the actor-critic's gradients separately (auxiliary
    gradients cannot shrink the policy step); 'global': one norm over all parameters"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    norm_reward: bool = True
    """divide rewards by a running std of the discounted return (as gymnasium NormalizeReward)"""
    reward_clip: float | None = None
    """clip the normalised rewards to [-reward_clip, reward_clip] (SB3 VecNormalize: 10, the
    paper preset); None: no clipping"""
    norm_obs_keys: tuple[str, ...] = ("proprio",)
    """observation keys normalised by running mean/std before the method: () or (proprio,)
    (the released code normalises none)"""
    target_kl: float | None = None
    """stop the epochs of an update early when the approximate KL exceeds this (None: never)"""
    log_std_init: float = -0.5
    """initial log standard deviation of the Gaussian policy (state-independent)"""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """hidden layer sizes of the actor and critic MLPs (Tanh) on the method's features"""

    # --- representation --------------------------------------------------------------------
    method_options: tuple[str, ...] = ()
    """options of the method as key=value, applied over the preset's (e.g. k=5 tau=0.1)"""

    # --- runtime ---------------------------------------------------------------------------
    device: str = "auto"
    """torch device: auto (CUDA, else MPS, else CPU), cpu, cuda, cuda:N, mps"""
    precision: str = "auto"
    """encoder compute precision: auto (bfloat16 autocast on a CUDA GPU with bfloat16 and on a CPU
    with native bfloat16, e.g. AMX; float32 elsewhere), fp32, bf16. Weights, optimizer state,
    losses and the policy heads are always float32"""
    torch_threads: int = 2
    """torch intra-op threads (0: torch's default)"""
    max_train_minutes: float | None = 13.5
    """stop training after this many minutes of this session (then the final checkpoint and
    evaluation run as usual); None: train to total_steps"""
    checkpoint_every: int = 20_000
    """save a checkpoint every this many environment steps (and always at the end)"""
    keep_checkpoints: int = 3
    """how many of the newest periodic checkpoints to keep (step 0 and final are kept too)"""
    eval_episodes: int = 20
    """episodes of the final evaluation; 0 to skip"""
    eval_deterministic: bool = False
    """final evaluation (and `vitas eval`'s default) acts with the Gaussian's mean; False samples
    the trained stochastic policy (as cleanrl's evaluation does)"""
    progress: bool = True
    """show a progress bar"""
    print_config: bool = False
    """print the fully resolved configuration as JSON (these fields after the preset, the
    method's options and its whole config, the task's options) and exit without training"""

    def __post_init__(self) -> None:
        def need(cond: bool, name: str, allowed: str) -> None:
            if not cond:
                raise ValueError(f"{name}={getattr(self, name)!r} is invalid; allowed: {allowed}")

        need(self.preset in PRESET_NAMES, "preset", " | ".join(PRESET_NAMES))
        need(isinstance(self.task, str) and bool(self.task), "task", "a task name")
        need(isinstance(self.method, str) and bool(self.method), "method", "a method name")
        need(self.total_steps > 0, "total_steps", "an integer > 0")
        need(self.num_envs >= 1, "num_envs", "an integer >= 1")
        need(self.num_steps >= 1, "num_steps", "an integer >= 1")
        need(self.frame_stack >= 1, "frame_stack", "an integer >= 1")
        need(self.vector in ("sync", "async"), "vector", "sync | async")
        need(self.minibatch_size >= 2, "minibatch_size", "an integer >= 2")
        if self.minibatch_size > self.batch_size:
            raise ValueError(
                f"minibatch_size={self.minibatch_size} is larger than the rollout "
                f"(num_envs x num_steps = {self.num_envs} x {self.num_steps} = {self.batch_size}); "
                f"allowed: 2..{self.batch_size}"
            )
        need(self.update_epochs >= 1, "update_epochs", "an integer >= 1")
        need(self.learning_rate > 0 and math.isfinite(self.learning_rate), "learning_rate", "> 0")
        need(self.adam_eps > 0, "adam_eps", "> 0")
        need(0.0 <= self.gamma <= 1.0, "gamma", "[0, 1]")
        need(0.0 <= self.gae_lambda <= 1.0, "gae_lambda", "[0, 1]")
        need(self.clip_coef > 0, "clip_coef", "> 0")
        need(self.ent_coef >= 0, "ent_coef", ">= 0")
        need(self.vf_coef >= 0, "vf_coef", ">= 0")
        need(self.max_grad_norm > 0, "max_grad_norm", "> 0")
        need(self.grad_clip in ("per_module", "global"), "grad_clip", "per_module | global")
        need(self.target_kl is None or self.target_kl > 0, "target_kl", "None or > 0")
        need(
            self.reward_clip is None
            or (isinstance(self.reward_clip, (int, float)) and math.isfinite(self.reward_clip)
                and self.reward_clip > 0),
            "reward_clip",
            "None or a finite float > 0",
        )
        need(math.isfinite(self.log_std_init), "log_std_init", "a finite float")
        need(
            len(self.hidden_sizes) >= 1 and all(h >= 1 for h in self.hidden_sizes),
            "hidden_sizes",
            "one or more positive integers",
        )
        need(self.torch_threads >= 0, "torch_threads", "an integer >= 0")
        need(self.precision in ("auto", "fp32", "bf16"), "precision", "auto | fp32 | bf16")
        need(
            self.max_train_minutes is None or self.max_train_minutes > 0,
            "max_train_minutes",
            "None or > 0",
        )
        need(self.checkpoint_every >= 1, "checkpoint_every", "an integer >= 1")
        need(self.keep_checkpoints >= 1, "keep_checkpoints", "an integer >= 1")
        need(self.eval_episodes >= 0, "eval_episodes", "an integer >= 0")
        self.norm_obs_keys = tuple(self.norm_obs_keys)
        bad = [k for k in self.norm_obs_keys if k != "proprio"]
        if bad:
            raise ValueError(
                f"norm_obs_keys={self.norm_obs_keys!r}: {bad} cannot be normalised; "
                "allowed: proprio (images and touch go to the method as they are)"
            )
        self.env_options = tuple(self.env_options)
        self.method_options = tuple(self.method_options)
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        parse_kv(self.env_options, "env_options")  # validate the syntax now
        parse_kv(self.method_options, "method_options")

    # --- derived values --------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        """Samples per rollout: num_envs x num_steps."""
        return self.num_envs * self.num_steps

    @property
    def num_minibatches(self) -> int:
        """Minibatches per epoch (the rollout's last partial minibatch is dropped)."""
        return self.batch_size // self.minibatch_size

    @property
    def num_updates(self) -> int:
        """Rollout+update iterations needed to reach total_steps (rounded up)."""
        return -(-self.total_steps // self.batch_size)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return parse_kv(self.env_options, "env_options")

    @property
    def method_kwargs(self) -> dict[str, Any]:
        """The preset's method options for this method, updated by ``method_options``."""
        base = preset_method_options(self.preset, self.method)
        base.update(parse_kv(self.method_options, "method_options"))
        return base

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        return config_from_dict(cls, d, "config")


def pin_image_size(config: dict[str, Any], spec: dict[str, Any] | None) -> dict[str, Any]:
    """A saved run config (``config.json``, a checkpoint's ``meta["config"]``) with the camera
    size the run was trained at added to its ``env_options``, read from the checkpoint's
    observation spec (``spec["rgb"]`` = [F, H, W, 3]); unchanged when the options name
    ``image_size`` or there is no camera.

    Run folders record the task options that were given, not the task's defaults, and a
    default can change (insertion-easy's camera went from 64x64 to 32x32 on 2026-12-21): a run
    resumed or evaluated later must still see the frames its encoders were built for."""
    rgb = (spec or {}).get("rgb")
    opts = list(config.get("env_options") or [])
    if not rgb or any(str(o).split("=", 1)[0].strip() == "image_size" for o in opts):
        return config
    return {**config, "env_options": [*opts, f"image_size={int(rgb[1])}"]}


def pin_tactile_size(config: dict[str, Any], spec: dict[str, Any] | None) -> dict[str, Any]:
    """As ``pin_image_size`` for the taxel grid: ``tactile_size`` from the checkpoint's spec
    (``spec["tactile"]`` = [F, P*C, H, W]) where the task has that option and the run's options
    do not name it (insertion-easy's pads went from 32x32 to 16x16 on 2026-12-22)."""
    tac = (spec or {}).get("tactile")
    opts = list(config.get("env_options") or [])
    try:
        has = "tactile_size" in task_info(str(config.get("task"))).defaults
    except ValueError:  # an unknown task fails later, with its own message
        has = False
    if not tac or not has or any(str(o).split("=", 1)[0].strip() == "tactile_size" for o in opts):
        return config
    return {**config, "env_options": [*opts, f"tactile_size={int(tac[2])}"]}


def pin_task_options(
    config: dict[str, Any], spec: dict[str, Any] | None = None,
    recorded: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A saved run config (``config.json``, a checkpoint's ``meta["config"]``) that rebuilds
    the task the run was trained on, whatever the task's defaults are today.

    ``recorded``: the run's every task option as trained (``vitas.envs.registry.
    recorded_options``; kept in config.json and in each checkpoint since 2026-12-21), default
    ``config["task_options"]``. Each recorded option that was not given and whose default has
    changed since is added to ``env_options``; options given explicitly stay as they are, and
    unchanged defaults are not repeated (so a run's env_options still say what was chosen).
    Runs recorded before then have no record: their camera size and taxel grid are pinned from
    the checkpoint's observation spec (``pin_image_size``, ``pin_tactile_size``), and any other
    option added to the task since with the value the task declares for older runs
    (``vitas.envs.registry.legacy_options``; insertion-easy's is ``tactile_size=32``).
    The result has no ``task_options`` key (it is a run-folder record, not a TrainConfig field).
    """
    if recorded is None:
        recorded = config.get("task_options")
    config = {k: v for k, v in config.items() if k != "task_options"}
    if not isinstance(recorded, dict):
        # no record: the camera and the taxel grid from the spec, and the other options added
        # to the task since (such runs predate them all) with the value the task declares
        config = pin_tactile_size(pin_image_size(config, spec), spec)
        recorded = {}
    given = parse_kv(config.get("env_options") or [], "env_options")
    pins = [f"{k}={format_value(v)}" for k, v in pinned_options(str(config["task"]), recorded, given).items()]
    if not pins:
        return config
    return {**config, "env_options": [*(config.get("env_options") or []), *pins]}


def pin_method_options(config: dict[str, Any], spec: dict[str, Any] | None,
                       recorded: Any) -> dict[str, Any]:
    """A saved run config whose method builds as the run's checkpoints recorded it.

    ``recorded``: the method's ``config_dict()`` as trained (a checkpoint's
    ``meta["method_config"]``), ``spec`` its observation spec (``meta["spec"]``). Every field
    that would build differently today (a changed constructor default or preset option) is
    added to ``method_options`` with its recorded value (``pinned_method_options``); without a
    record or a spec the config is returned as it is.
    """
    if not isinstance(recorded, dict) or not isinstance(spec, dict):
        return config
    cfg = TrainConfig.from_dict({k: v for k, v in config.items() if k not in ("method_kwargs", "task_options")})
    pins = pinned_method_options(cfg.method, ObsSpec.from_json(spec), cfg.method_kwargs, recorded)
    if not pins:
        return config
    given = list(config.get("method_options") or [])
    return {**config, "method_options": [*given, *(f"{k}={format_value(v)}" for k, v in pins.items())]}


# The `paper` preset: the released ViTaS code's PPO (shared/notes/reference_implementations.md).
_PAPER: dict[str, Any] = {
    "num_envs": 32,
    "num_steps": 128,
    "minibatch_size": 512,
    "update_epochs": 10,
    "learning_rate": 1e-4,
    "adam_eps": 1e-5,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_coef": 0.2,
    "ent_coef": 0.0,
    # SB3's vf_coef 0.5 multiplies MSE(returns, values); vitas's value loss is cleanrl's
    # 0.5 * MSE (vitas.rl.ppo), so the release's weight is vf_coef 1.0 here
    "vf_coef": 1.0,
    "max_grad_norm": 0.5,
    "total_steps": 3_000_000,
    "frame_stack": 4,
    "norm_reward": True,
    "reward_clip": 10.0,  # SB3 VecNormalize(clip_reward=10.0), the release's reward normaliser
    "clip_vloss": False,  # SB3 PPO(clip_range_vf=None): no value clipping in the release
    "anneal_lr": False,
    "vector": "async",
    "checkpoint_every": 100_000,
    "hidden_sizes": (256, 256),
    "log_std_init": 0.0,
    "norm_obs_keys": (),
    "torch_threads": 0,
    "max_train_minutes": None,
}

# The `cpu` preset: the same PPO with the changes that fit a 2-core CPU (docs/training.md has the
# measured curve). Only the differences from `paper` are listed.
_CPU = {
    **_PAPER,
    "num_envs": 8,
    "vf_coef": 0.5,  # 0.25 x MSE: the weight the main job's measured runs used
    "minibatch_size": 128,
    "update_epochs": 8,
    "learning_rate": 3e-4,
    "total_steps": 150_000,
    "vector": "sync",
    "checkpoint_every": 20_000,
    "torch_threads": 2,
    "log_std_init": -0.5,
    "norm_obs_keys": ("proprio",),
    "max_train_minutes": 13.5,
    # kept from before the paper preset followed the release here: the main job's measured
    # runs (docs/training.md) used value clipping and unclipped normalised rewards
    "clip_vloss": True,
    "reward_clip": None,
}

PRESETS: dict[str, dict[str, Any]] = {"paper": _PAPER, "cpu": _CPU}

def preset_method_options(preset: str, method: str) -> dict[str, Any]:
    """The method options preset ``preset`` gives method ``method``: declared by the method's
    registry entry (``MethodEntry.presets``); ``--method-options`` entries are applied on top."""
    return preset_options(preset, method)


def preset_config(name: str = "cpu", **overrides: Any) -> TrainConfig:
    """The TrainConfig of preset ``name`` for the method in ``overrides`` (default ``vitas``):
    the preset's fields, then what the preset gives that method (``MethodEntry.train_presets``,
    e.g. ``frame_stack=9`` for VTT under ``paper``), then ``overrides`` (ValueError on bad names)."""
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is unknown; allowed: {' | '.join(PRESET_NAMES)}")
    method = overrides.get("method", TrainConfig.method)
    per_method = preset_train_options(name, method) if isinstance(method, str) else {}
    return TrainConfig(**{**PRESETS[name], **per_method, "preset": name, **overrides})


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
@dataclass
class ResumeArgs:
    """Continue a run from its newest intact checkpoint (the rest of the config is the run's)."""

    resume: str
    """run folder to continue"""
    total_steps: int | None = None
    """new total environment steps, to extend a run (default: the run's)"""
    device: str | None = None
    """torch device: auto, cpu, cuda, cuda:N, mps (default: the run's)"""
    eval_episodes: int | None = None
    """episodes of the final evaluation; 0 to skip (default: the run's)"""
    progress: bool = True
    """show a progress bar"""

    def apply(self, saved: dict[str, Any]) -> TrainConfig:
        """The run's saved config with these overrides (validated by TrainConfig)."""
        d = {k: v for k, v in saved.items() if k not in ("method_kwargs", "task_options")}
        for name in ("total_steps", "device", "eval_episodes"):
            if getattr(self, name) is not None:
                d[name] = getattr(self, name)
        d["progress"] = self.progress
        return TrainConfig.from_dict(d)


def parse_config(argv: list[str]) -> TrainConfig:
    """``--preset`` picks the defaults; every TrainConfig field is then a flag (tyro)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="cpu")
    pre.add_argument("--method", default=TrainConfig.method)
    known, _ = pre.parse_known_args(argv)
    check_choice("preset", known.preset, PRESET_NAMES)
    return parse_cli(
        TrainConfig,
        argv,
        prog="vitas train",
        description="Train a policy with PPO (ViTaS by default). `--preset paper|cpu` sets the "
        "defaults shown below; `vitas train --resume RUN_DIR [--total-steps N]` continues a run.",
        default=preset_config(known.preset, method=known.method),
    )


def parse_resume(argv: list[str]) -> ResumeArgs:
    """The flags of ``vitas train --resume RUN_DIR`` (tyro)."""
    return parse_cli(ResumeArgs, argv, prog="vitas train --resume", description="continue a run")
