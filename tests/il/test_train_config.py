"""train-il's learning-rate schedule (diffusers' get_cosine_schedule_with_warmup against the former
hand-written schedule) and the typed command lines of train-il, eval-il and collect."""

import math

import pytest
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup

from tests.il.test_il_smoke import TINY, synthetic_demos
from vitas.config import parse_cli
from vitas.envs import EXPERT_MAX_STEPS
from vitas.il import collect as il_collect
from vitas.il import evaluate as il_eval
from vitas.il import train as il_train


def former_lr_lambda(warmup: int, total: int):
    """The schedule train-il used before diffusers' (kept here as the reference)."""

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        prog = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, prog)))

    return f


@pytest.mark.parametrize("warmup,total", [(1, 10), (5, 50), (50, 500), (10, 10), (3, 7), (500, 5000)])
def test_diffusers_cosine_schedule_against_the_former_one(warmup, total):
    """Every update from the end of the warm-up to the last one: the same factor. In the warm-up
    diffusers (DP's own schedule) uses u / W where the former used (u + 1) / W: one update later,
    so DP's first update runs at lr 0."""
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    lam = get_cosine_schedule_with_warmup(opt, warmup, total).lr_lambdas[0]
    old = former_lr_lambda(warmup, total)
    for u in range(warmup, total + 1):
        assert lam(u) == pytest.approx(old(u), abs=1e-12), u
    assert lam(0) == 0.0
    for u in range(1, warmup):
        assert lam(u) == pytest.approx(u / warmup) == pytest.approx(old(u - 1))


def test_trainer_schedule_caps_the_warmup_and_ends_at_zero(tmp_path, torch_threads):
    """20 updates, warm-up 5 capped at 10% -> W = 2: lr * (0, 1/2, then cosine over 18 updates)."""
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr")
    cfg = parse_cli(il_train.TrainILConfig, [
        "--demos", str(demos), "--method", "dp-cnn", "--method-options", "feature_dim=8",
        "--max-updates", "20", "--batch-size", "4", "--warmup-updates", "5", "--lr", "0.5", *TINY,
    ], prog="t", description="")
    tr = il_train.ILTrainer(cfg, torch.device("cpu"))
    assert tr.total_updates == 20 and tr.warmup == 2
    lrs = []
    for _ in range(21):
        lrs.append(tr.opt.param_groups[0]["lr"])
        tr.opt.step()
        tr.sched.step()
    want = [0.0, 0.25] + [0.25 * (1 + math.cos(math.pi * (u - 2) / 18)) for u in range(2, 21)]
    assert lrs == pytest.approx(want, abs=1e-12)
    assert lrs[20] == pytest.approx(0.0, abs=1e-12)


def test_train_il_config_merges_preset_and_method_options(tmp_path):
    argv = ["--demos", "d.zarr", "--method", "vitas", "--method-options", "k=3", "lam=0.5",
            "--policy-options", "horizon=8", "down_dims=[16,32]", "n_action_steps=4"]
    cfg = parse_cli(il_train.TrainILConfig, argv, prog="t", description="")
    kw = cfg.method_kwargs
    assert kw["k"] == 3 and kw["lam"] == 0.5 and kw["encoder_size"] == "small"  # cpu preset under
    pc = cfg.policy_config()
    assert pc.method == "vitas" and pc.horizon == 8 and pc.down_dims == (16, 32)
    paper = parse_cli(il_train.TrainILConfig, [*argv, "--preset", "paper"], prog="t", description="")
    assert "encoder_size" not in paper.method_kwargs  # the paper preset: the paper's sizes
    again = il_train.TrainILConfig.from_dict(cfg.to_dict())  # config.json round trip (resume)
    assert again == cfg


def test_eval_il_flags_and_errors(tmp_path, capsys):
    cfg = parse_cli(il_eval.EvalILConfig, [
        "RUN", "--no-ema", "--episodes", "3", "--num-inference-steps", "4", "--inference", "ddpm",
        "--env-options", "max_episode_steps=20", "noise=0.05"], prog="t", description="")
    assert (cfg.run, cfg.ema, cfg.episodes, cfg.num_inference_steps, cfg.inference) == ("RUN", False, 3, 4, "ddpm")
    assert cfg.env_options == ("max_episode_steps=20", "noise=0.05")
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    assert il_eval.main([str(tmp_path / "run")]) == 2
    assert "no valid checkpoint in" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        il_eval.main([str(tmp_path / "run"), "--episodes", "0"])
    assert e.value.code == 2
    eta = parse_cli(il_eval.EvalILConfig, ["RUN", "--ddim-eta", "1.0"], prog="t", description="")
    assert eta.ddim_eta == 1.0 and cfg.ddim_eta is None  # None: the policy's own value
    with pytest.raises(SystemExit) as e:
        il_eval.main([str(tmp_path / "run"), "--ddim-eta", "2"])
    assert e.value.code == 2


def test_collect_flags_and_env_options():
    cfg = parse_cli(il_collect.CollectConfig, ["--task", "stack", "--episodes", "2", "--out", "d.zarr"],
                    prog="t", description="")
    assert cfg.env_kwargs == {"image_size": 64, "max_episode_steps": EXPERT_MAX_STEPS["stack"]}
    assert cfg.extra_cameras and not cfg.resume
    cfg = parse_cli(il_collect.CollectConfig, [
        "--task", "stack", "--episodes", "2", "--out", "d.zarr", "--no-extra-cameras",
        "--env-options", "image_size=32", "max_episode_steps=9"], prog="t", description="")
    assert cfg.env_kwargs == {"image_size": 32, "max_episode_steps": 9} and not cfg.extra_cameras
    with pytest.raises(ValueError, match=r"task='lift' is invalid; allowed: .*stack"):
        il_collect.CollectConfig(task="lift", episodes=1, out="d.zarr")
    with pytest.raises(ValueError, match="episodes=0 is invalid"):
        il_collect.CollectConfig(task="stack", episodes=0, out="d.zarr")
