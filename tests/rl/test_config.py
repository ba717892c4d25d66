"""TrainConfig presets, validation and the `vitas train` bad-input paths (nothing written)."""

import json

import pytest

from tests.rl import _toys
from vitas.rl.config import TrainConfig, parse_kv, preset_config
from vitas.rl.train import main, parse_config


@pytest.fixture(autouse=True)
def _register():
    _toys.register()


def test_paper_preset_is_the_released_settings():
    c = preset_config("paper")
    assert (c.num_envs, c.num_steps, c.batch_size, c.minibatch_size, c.update_epochs) == (
        32,
        128,
        4096,
        512,
        10,
    )
    assert (c.learning_rate, c.adam_eps, c.gamma, c.gae_lambda, c.clip_coef) == (
        1e-4,
        1e-5,
        0.99,
        0.95,
        0.2,
    )
    # vf_coef 1.0 x vitas's 0.5 * MSE = SB3's vf_coef 0.5 x MSE (the release's value term)
    assert (c.ent_coef, c.vf_coef, c.max_grad_norm, c.total_steps, c.frame_stack) == (
        0.0,
        1.0,
        0.5,
        3_000_000,
        4,
    )
    assert c.norm_reward and c.num_minibatches == 8 and c.norm_obs_keys == ()
    assert c.max_train_minutes is None and c.method_kwargs == {}
    # SB3 PPO's clip_range_vf=None and VecNormalize's clip_reward=10, as the release runs them
    assert c.clip_vloss is False and c.reward_clip == 10.0
    cpu = preset_config("cpu")  # the main job keeps the settings of its measured runs
    assert cpu.clip_vloss is True and cpu.reward_clip is None


def test_default_is_cpu_preset_and_cli_overrides():
    assert TrainConfig() == preset_config("cpu")
    c = parse_config([])
    assert c.preset == "cpu" and c.task == "insertion-easy" and c.method == "vitas"
    c = parse_config(
        [
            "--preset",
            "paper",
            "--seed",
            "3",
            "--num-envs",
            "8",
            "--method-options",
            "k=5",
            "variant=released",
            "--env-options",
            "noise=0.1",
        ]
    )
    assert (c.preset, c.seed, c.num_envs, c.learning_rate) == ("paper", 3, 8, 1e-4)
    assert c.method_kwargs == {**c.method_kwargs, "k": 5, "variant": "released"}
    assert c.env_kwargs == {"noise": 0.1}
    assert TrainConfig.from_dict(c.to_dict()) == c


def test_cpu_preset_method_options_keep_what_defines_an_ablation():
    from vitas.rl.config import preset_method_options as opts

    assert opts("cpu", "vitas") == {"encoder_size": "small", "cvae_size": "small", "lam": 0.1, "mu": 0.01}
    assert "lam" not in opts("cpu", "vitas-no-contrastive")  # lambda stays 0 (ablation S)
    assert opts("cpu", "cnn") == {"encoder_size": "small"}
    assert opts("paper", "vitas") == {}  # the paper preset: the paper's weights
    c = parse_config(["--method", "vitas-no-contrastive"])
    from vitas.methods.registry import build_method
    from vitas.spec import ObsSpec

    rep = build_method(c.method, ObsSpec(rgb=(1, 64, 64, 3), tactile=(1, 6, 32, 32)), **c.method_kwargs)
    assert rep.config.lam == 0.0 and rep.config.mu == 0.01 and not rep.contrastive


def test_help_lists_fields_with_docstrings(capsys):
    with pytest.raises(SystemExit) as e:
        parse_config(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--minibatch-size" in out and "surrogate clipping coefficient" in out


@pytest.mark.parametrize(
    "kw,msg",
    [
        ({"total_steps": -5}, "total_steps=-5"),
        ({"minibatch_size": 2048}, "minibatch_size=2048 is larger than the rollout"),
        ({"gamma": 1.5}, "gamma=1.5"),
        ({"vector": "threads"}, "vector='threads'"),
        ({"hidden_sizes": ()}, "hidden_sizes"),
        ({"method_options": ("k5",)}, "not of the form key=value"),
        ({"precision": "fp16"}, "precision='fp16'"),
        ({"reward_clip": 0.0}, "reward_clip=0.0"),
        ({"reward_clip": float("inf")}, "reward_clip=inf"),
    ],
)
def test_bad_values_name_the_field(kw, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        preset_config("cpu", **kw)


def test_parse_kv():
    assert parse_kv(["a=1", "b=0.5", "c=true", "d=paper", "e=False", "f=[1,2]"], "x") == {
        "a": 1,
        "b": 0.5,
        "c": True,
        "d": "paper",
        "e": False,
        "f": [1, 2],
    }


def _toy(tmp_path, *extra):
    return _toys.TOY_ARGS + [
        "--total-steps",
        "256",
        "--eval-episodes",
        "0",
        "--run-dir",
        str(tmp_path / "run"),
        *extra,
    ]


@pytest.mark.parametrize(
    "extra,msg",
    [
        (["--task", "no-such-task"], "unknown task 'no-such-task'"),
        (["--method", "no-such-method"], "unknown method 'no-such-method'"),
        (
            ["--method-options", "k=100"],
            "k=100 (positives per sample) is larger than minibatch_size=64",
        ),
        (["--env-options", "bogus=1"], "unknown option(s) ['bogus']"),
        (["--device", "cuda:7"], "device='cuda:7'"),
    ],
)
def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, capsys, extra, msg):
    assert main(_toy(tmp_path, *extra)) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_refuses_non_empty_run_dir_without_resume(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "precious.txt").write_text("keep me")
    assert main(_toy(tmp_path)) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["precious.txt"]


def test_resume_of_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert main(["--resume", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_paper_preset_gives_every_baseline_its_paper_size():
    """`vitas train --preset paper --method m3l` builds the paper-size M3L (and so on for every
    baseline), the cpu preset the small one; derived from the registry, no list of names."""
    from vitas.methods.registry import list_methods

    for name in list_methods("baseline"):
        assert preset_config("paper", method=name).method_kwargs == {"size": "paper"}, name
        assert preset_config("cpu", method=name).method_kwargs == {"size": "small"}, name
    c = parse_config(["--preset", "paper", "--method", "m3l", "--method-options", "mask_ratio=0.9"])
    assert c.method_kwargs == {"size": "paper", "mask_ratio": 0.9}


@pytest.mark.parametrize("preset", ["paper", "cpu"])
def test_print_config_shows_the_resolved_run_and_writes_nothing(preset, tmp_path, capsys,
                                                               monkeypatch):
    import json

    from vitas.methods.registry import list_methods, method_info

    monkeypatch.chdir(tmp_path)
    names = list_methods()
    assert {"vitas", "m3l", "vtt"} <= set(names)
    for name in ("vitas", "m3l"):
        assert main(["--preset", preset, "--method", name, "--print-config",
                     "--env-options", "noise=0.05"]) == 0
        out = json.loads(capsys.readouterr().out)
        cfg = preset_config(preset, method=name)
        assert out["train"]["preset"] == preset and out["train"]["method"] == name
        assert out["train"]["clip_vloss"] == cfg.clip_vloss
        assert out["train"]["reward_clip"] == cfg.reward_clip
        assert out["train"]["minibatch_size"] == cfg.minibatch_size
        assert "print_config" not in out["train"]
        # method options = the registry's preset options; the config is the built method's
        assert out["method"]["options"] == method_info(name).presets.get(preset, {})
        for k, v in out["method"]["options"].items():
            assert out["method"]["config"][k] == v
        assert out["method"]["parameters"] > 0
        # the task's options after its defaults, with the flag applied
        assert out["env"]["options"]["noise"] == 0.05
        assert out["env"]["options"]["image_size"] == 32 and out["env"]["action_dim"] == 3  # insertion-easy
    assert main(["--preset", preset, "--print-config"]) == 0
    vitas_cfg = json.loads(capsys.readouterr().out)["method"]["config"]
    want = ("paper", "paper", 1.0, 0.1) if preset == "paper" else ("small", "small", 0.1, 0.01)
    got = (vitas_cfg["encoder_size"], vitas_cfg["cvae_size"], vitas_cfg["lam"], vitas_cfg["mu"])
    assert got == want and vitas_cfg["k"] == 10 and vitas_cfg["t_switch"] == 100
    assert list(tmp_path.iterdir()) == []  # no run folder, nothing written


def test_print_config_rejects_what_training_would_reject(capsys):
    assert main(["--print-config", "--method-options", "k=500"]) == 2  # k > minibatch 128
    assert "k=500" in capsys.readouterr().err


def test_paper_preset_frame_stack_per_method_as_released():
    # the released train.py: frame_stack 4, set to 9 for vtt / poe / concat (paper preset only)
    import dataclasses

    from vitas.methods.registry import list_methods, method_info

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    nine = {"vtt", "poe", "concat"}
    for name in list_methods():
        for preset, opts in method_info(name).train_presets.items():
            assert set(opts) <= fields, (name, preset)  # only TrainConfig fields
        want = 9 if name in nine else 4
        assert preset_config("paper", method=name).frame_stack == want, name
        assert preset_config("cpu", method=name).frame_stack == 4, name
    assert parse_config(["--preset", "paper", "--method", "vtt"]).frame_stack == 9
    assert parse_config(["--method=poe", "--preset=paper"]).frame_stack == 9
    assert parse_config(["--preset", "paper", "--method", "vtt", "--frame-stack", "4"]).frame_stack == 4
    assert preset_config("paper", method="vtt", frame_stack=2).frame_stack == 2  # flags win


def test_a_removed_field_loads_when_it_meant_todays_behaviour_and_is_refused_otherwise():
    """Run folders written before ``encoder_epochs`` was taken out: 0 (every epoch runs the
    method, today's PPO) loads as the same config; 2 (heads-only epochs) cannot be rebuilt."""
    d = TrainConfig().to_dict()
    assert TrainConfig.from_dict({**d, "encoder_epochs": 0}) == TrainConfig()
    with pytest.raises(ValueError, match=r"encoder_epochs=2 was removed .* cannot rebuild"):
        TrainConfig.from_dict({**d, "encoder_epochs": 2})
    with pytest.raises(ValueError, match=r"unknown config field\(s\) \['no_such_field'\]"):
        TrainConfig.from_dict({**d, "no_such_field": 1})


def test_pin_image_size_keeps_the_camera_a_run_was_trained_at():
    """Old run folders recorded no image_size; insertion-easy's default went 64 -> 32, so a
    resumed or evaluated run takes the size from its checkpoint's spec."""
    from vitas.rl.config import pin_image_size

    old = {"task": "insertion-easy", "env_options": []}
    spec = {"rgb": [4, 64, 64, 3], "tactile": [4, 6, 32, 32]}
    assert pin_image_size(old, spec)["env_options"] == ["image_size=64"]
    assert old["env_options"] == []  # the input is not modified
    given = {"task": "insertion-easy", "env_options": ["noise=0.1", "image_size = 16"]}
    assert pin_image_size(given, spec) is given  # an explicit size wins
    assert pin_image_size(old, {"rgb": None, "tactile": [4, 6, 32, 32]}) is old  # no camera
    assert pin_image_size(old, None) is old
    cfg = TrainConfig.from_dict({**TrainConfig().to_dict(), **pin_image_size(old, spec)})
    assert cfg.env_kwargs == {"image_size": 64}


def test_pin_task_options_rebuilds_the_task_a_run_recorded():
    """Since 2026-12-21 a run records every task option (defaults included). A recorded value
    whose default has changed since is pinned; given options and unchanged defaults are not
    repeated; without a record the camera size comes from the checkpoint's spec."""
    from vitas.envs.registry import recorded_options
    from vitas.rl.config import pin_task_options

    now = recorded_options("insertion-easy")
    assert now["image_size"] == 32 and now["peg_shapes"] == ["box"]  # JSON form: a list
    # the defaults as they are today: nothing to pin (the tuple default equals the list record)
    cfg = {"task": "insertion-easy", "env_options": ["noise=0.1"], "task_options": {**now, "noise": 0.1}}
    assert pin_task_options(cfg) == {"task": "insertion-easy", "env_options": ["noise=0.1"]}
    # two defaults changed since the run (camera 64, a string that reads as a number)
    old = {**now, "image_size": 64, "tactile_model": "5", "holder_range": 0.0125}
    cfg = {"task": "insertion-easy", "env_options": ["holder_range=0.0125"], "task_options": old}
    pinned = pin_task_options(cfg)
    assert pinned["env_options"] == ["holder_range=0.0125", "image_size=64", 'tactile_model="5"']
    assert "task_options" not in pinned and "task_options" in cfg  # the input is not modified
    parsed = TrainConfig.from_dict({**TrainConfig().to_dict(), **pinned}).env_kwargs
    assert parsed == {"holder_range": 0.0125, "image_size": 64, "tactile_model": "5"}
    # the record can come from a checkpoint's meta instead of the config
    assert pin_task_options({"task": "insertion-easy"}, None, {**now, "image_size": 64}) == {
        "task": "insertion-easy", "env_options": ["image_size=64"]}
    # no record (runs from before): the spec's camera size, as pin_image_size, and the 32x32
    # pads that runs had before tactile_size existed (the task declares it)
    spec = {"rgb": [4, 64, 64, 3]}
    assert pin_task_options({"task": "insertion-easy", "env_options": []}, spec)["env_options"] == [
        "image_size=64", "tactile_size=32"]


def test_format_value_reads_back_as_the_value():
    from vitas.config import format_value, parse_value

    for v in ["pad32", "5", "true", "null", "a b", 5, 0.0125, 3.141592653589793, True, None,
              ["box", "cyl"], {"a": 1}]:
        assert parse_value(format_value(v)) == v, v
    assert format_value("pad32") == "pad32" and format_value("5") == '"5"'
    assert format_value(("box",)) == '["box"]'


def test_pin_method_options_keeps_the_method_a_run_recorded():
    """The newest checkpoint's ``method_config`` against today's build of the saved config:
    differing fields are appended to method_options; none without a record or spec."""
    from dataclasses import asdict

    from vitas.methods.registry import build_method
    from vitas.rl.config import pin_method_options
    from vitas.spec import ObsSpec

    spec = ObsSpec(rgb=(2, 32, 32, 3), tactile=(2, 6, 32, 32), proprio=(2, 10))
    saved = TrainConfig().to_dict()
    cfg = TrainConfig.from_dict(saved)
    rec = json.loads(json.dumps(build_method(cfg.method, spec, **cfg.method_kwargs).config_dict()))
    js = json.loads(json.dumps(asdict(spec)))
    assert pin_method_options(saved, js, rec) == saved  # nothing changed
    assert pin_method_options(saved, None, {**rec, "tau": 0.3}) == saved  # no spec: as it is
    pinned = pin_method_options({**saved, "method_options": ["k=5"]}, js, {**rec, "k": 5, "tau": 0.3})
    assert pinned["method_options"] == ["k=5", "tau=0.3"]
    assert TrainConfig.from_dict(pinned).method_kwargs["tau"] == 0.3
