"""``vitas figures recon`` (vitas.figures): the reconstruction panels, MSE plot and tables from
run folders, on untrained checkpoints of the test-only toy task (16 x 16 frames) written by the
PPO trainer's own checkpoint code: the files and their sizes, the frames (FrameStack's), the noise
(ObservationNoise's definition), the mask, the CVAE's reconstruction modes, M3L's decoder path,
and the errors."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tests.rl import _toys
from vitas import figures
from vitas.cli import main as cli_main
from vitas.envs import make_env
from vitas.methods.baselines._common import rgb_stack
from vitas.methods.baselines.m3l import patchify
from vitas.methods.registry import build_method
from vitas.rl.agent import obs_to_torch
from vitas.rl.config import preset_config
from vitas.rl.train import Trainer
from vitas.runs import TrainingRun
from vitas.spec import ObsSpec

CPU = torch.device("cpu")


def _make_run(path, method: str, frame_stack: int = 2):
    """An untrained (step 0) PPO checkpoint of ``method`` on the toy task, as the trainer saves it."""
    cfg = preset_config(
        "cpu", task=_toys.TOY_TASK, method=method, num_envs=1, num_steps=16, minibatch_size=16,
        frame_stack=frame_stack, env_options=("image_size=16",), precision="fp32", device="cpu",
        torch_threads=1, vector="sync", eval_episodes=0, run_dir=str(path),
    )
    trainer = Trainer(cfg, CPU)
    try:
        run = TrainingRun.create(path, {**cfg.to_dict(), "method_kwargs": trainer.method_kwargs},
                                 kind="ppo", keep=2)
        trainer.save(run)
    finally:
        trainer.close()
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    _toys.register()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    try:
        return {
            "vitas": _make_run(root / "vitas", "vitas"),
            "m3l": _make_run(root / "m3l", "m3l", frame_stack=3),  # another frame stack
            "con": _make_run(root / "con", "vitas-block-con-grad"),
            "cvae": _make_run(root / "cvae", "vitas-block-cvae-grad"),
            "nocvae": _make_run(root / "nocvae", "vitas-no-cvae"),
        }
    finally:
        torch.set_num_threads(threads)


def _px(rows: int, cols: int) -> tuple[int, int]:
    # 0.6 in title + 1 in per row + 0.1 in margin; 1.6 in labels + 1 in per column + 0.1 in
    # margin; 100 dpi
    return round((0.7 + rows) * 100), round((1.7 + cols) * 100)


def test_cli_writes_every_panel_plot_and_table(runs, tmp_path, capsys, torch_threads):
    torch_threads(1)
    out = tmp_path / "fig"
    rc = figures.main(["recon", "--runs", str(runs["vitas"]), str(runs["m3l"]), str(runs["con"]),
                       str(runs["cvae"]), "--task", _toys.TOY_TASK, "--noise", "0", "0.1", "0.5",
                       "--frames", "3", "--seed", "2", "--steps-into-episode", "3",
                       "--latent", "posterior", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    printed = json.loads(capsys.readouterr().out)
    # panel (a): ground truth + 3 levels x (input + 4 runs); (b): gt + 3 targets x (input + recon);
    # (c): gt + masked input + the 3 ViTaS-family runs; 3 frames per row
    rows = {"panel_a_noise": 1 + 3 * 5, "panel_b_targets": 7, "panel_c_masked": 5}
    for name, n in rows.items():
        png = mpimg.imread(out / f"{name}_posterior.png")
        assert png.shape[:2] == _px(n, 3), name
        assert png[..., :3].min() < 0.5  # not blank
        assert (out / f"{name}_posterior.pdf").read_bytes()[:5] == b"%PDF-"
    assert mpimg.imread(out / "mse_vs_noise_posterior.png").shape[:2] == (340, 1000)
    assert not (out / "panel_a_noise_prior.png").exists()  # only the latent modes asked for
    assert len(list(out.iterdir())) == 3 * 2 + 1 + 2
    assert sorted(printed["files"]) == sorted(str(p) for p in out.iterdir())
    table = (out / "recon_mse.md").read_text()
    assert "| run | noise on | sigma=0 | sigma=0.1 | sigma=0.5 |" in table
    assert table.count("| m3l | image only |") == 1 and "### Reconstruction MSE of the masked" in table
    assert "decoded from z ~ q(z | o, c) (posterior sample)" in table
    assert "central 8 x 8 px of 16 x 16 black" in table
    rec = json.loads((out / "recon.json").read_text())
    # 4 runs x 3 targets x 3 levels, + 3 ViTaS-family runs masked
    assert len(rec["mse"]) == 36 + 3 and rec["settings"]["steps_into_episode"] == 3
    assert all(0.0 <= r["mse"] <= 1.0 for r in rec["mse"])


def test_frames_are_framestack_frames_for_every_frame_stack(runs, tmp_path, torch_threads):
    torch_threads(1)
    res = figures.make_recon_figures([runs["vitas"], runs["m3l"]], tmp_path, noise=(0.0, 0.3),
                                     frames=2, seed=5, steps_into_episode=1, actions="random")
    # one axes per row: gt + 2 levels x (input + 2 runs); gt + masked input + vitas
    assert [len(f.axes) for f in (res.figures["panel_a_noise_prior"],
                                  res.figures["panel_c_masked_prior"])] == [1 + 2 * 3, 3]
    assert res.frames.seeds == [5, 6] and res.frames.steps == [1, 1]
    for fs in (2, 3):  # the toy env through FrameStack, reset padding included (1 step < F - 1)
        rng = np.random.default_rng([5, 3])  # --actions random: uniform from numpy, seeded (S, 3)
        for i in range(2):
            env = make_env(_toys.TOY_TASK, frame_stack=fs, image_size=16)
            obs, _ = env.reset(seed=5 + i)
            obs, *_ = env.step(rng.uniform(-1.0, 1.0, (2,)).astype(np.float32))
            assert not np.array_equal(obs["proprio"][-1], obs["proprio"][-2])  # it moved
            got = res.frames.stacked(fs)
            for k in ("rgb", "tactile", "proprio"):
                np.testing.assert_array_equal(got[k][i], obs[k])
    np.testing.assert_array_equal(res.frames.clean_frame, res.frames.obs["rgb"][:, -1] / 255.0)
    # the ground-truth row shows the clean frames, the input row at 0.3 the noisy ones: 16 px
    # frames 1 px apart
    ax = res.figures["panel_a_noise_prior"].axes
    gt = ax[0].get_images()[0].get_array()
    assert gt.shape == (16, 33, 3) and (gt[:, 16] == 1).all()
    np.testing.assert_allclose(gt[:, :16], res.frames.clean_frame[0])
    np.testing.assert_allclose(gt[:, 17:], res.frames.clean_frame[1])
    noisy = figures.add_noise(res.frames.obs, 0.3, "both", 5)["rgb"][:, -1] / 255.0
    np.testing.assert_allclose(ax[4].get_images()[0].get_array(), figures.frame_strip(noisy))


def test_noise_follows_observation_noise(torch_threads):
    rng = np.random.default_rng(0)
    obs = {"rgb": np.full((4, 2, 32, 32, 3), 128, np.uint8),
           "tactile": rng.standard_normal((4, 2, 3, 8, 8)).astype(np.float32)}
    same = figures.add_noise(obs, 0.0, "both", 1)
    assert all(np.array_equal(same[k], obs[k]) for k in obs)
    img = figures.add_noise(obs, 0.1, "image", 1, tactile_scale=2.0)
    tac = figures.add_noise(obs, 0.1, "touch", 1, tactile_scale=2.0)
    both = figures.add_noise(obs, 0.1, "both", 1, tactile_scale=2.0)
    assert np.array_equal(img["tactile"], obs["tactile"]) and np.array_equal(tac["rgb"], obs["rgb"])
    d_rgb = img["rgb"].astype(np.float64) - 128
    assert abs(d_rgb.std() - 25.5) < 0.5 and abs(d_rgb.mean()) < 0.3  # sigma = 0.1 x 255
    d_tac = tac["tactile"] - obs["tactile"]
    assert abs(d_tac.std() - 0.2) < 0.01  # sigma = 0.1 x tactile_scale
    assert np.array_equal(both["rgb"], img["rgb"]) and np.array_equal(both["tactile"], tac["tactile"])
    # one fixed draw scaled by the level; another seed, another draw
    d2 = figures.add_noise(obs, 0.2, "touch", 1, tactile_scale=2.0)["tactile"] - obs["tactile"]
    np.testing.assert_allclose(d2, 2 * d_tac, rtol=1e-5, atol=1e-6)
    assert not np.array_equal(figures.add_noise(obs, 0.1, "touch", 2)["tactile"], tac["tactile"])
    with pytest.raises(ValueError, match="noise level=-0.1 is invalid"):
        figures.add_noise(obs, -0.1, "both", 1)
    with pytest.raises(ValueError, match="noise target='rgb' is invalid"):
        figures.add_noise(obs, 0.1, "rgb", 1)


def test_mask_blackens_the_central_square_of_every_frame():
    obs = {"rgb": np.full((2, 3, 16, 16, 3), 200, np.uint8), "tactile": np.ones((2, 3, 3, 8, 8))}
    m = figures.mask_center(obs, 0.5)
    inside = np.zeros((16, 16), bool)
    inside[4:12, 4:12] = True
    assert (m["rgb"][:, :, inside] == 0).all() and (m["rgb"][:, :, ~inside] == 200).all()
    assert np.array_equal(m["tactile"], obs["tactile"]) and (obs["rgb"] == 200).all()
    assert figures.mask_box(64, 64, 0.5) == (16, 16, 32, 32)
    with pytest.raises(ValueError, match="mask_size=0"):
        figures.mask_center(obs, 0)


def test_posterior_at_noise_zero_is_the_cvae_forward_and_prior_its_decoder(runs, torch_threads):
    torch_threads(1)
    res = figures.compute_reconstructions([runs["vitas"]], noise=(0.0, 0.5), frames=3, seed=7,
                                          steps_into_episode=2, actions="random",
                                          latent=("posterior", "prior", "mean"))
    run = figures.load_run(runs["vitas"], CPU)
    m = run.method
    obs = obs_to_torch(run.obs_norm(res.frames.stacked(2)), CPU)
    with torch.no_grad():
        v, t = m.embed(obs)
        c = torch.cat([v, t], 1)
        frame = m.current_frame(obs)
        torch.manual_seed(7)
        posterior = m.cvae(frame, c)[0]
        cond = m.cvae.projector(c)
        z = torch.randn(3, m.cvae.latent_dim, generator=torch.Generator().manual_seed(7))
        prior = m.cvae.decode(z, cond)
        mean = m.cvae.decode(m.cvae.encode(frame, cond)[0], cond)
    hwc = lambda x: x.permute(0, 2, 3, 1).numpy()
    for target in figures.TARGETS:  # noise 0: every target is the clean observation
        np.testing.assert_array_equal(res.recons[("vitas", "posterior", target, 0.0)], hwc(posterior))
        np.testing.assert_array_equal(res.recons[("vitas", "prior", target, 0.0)], hwc(prior))
        np.testing.assert_array_equal(res.recons[("vitas", "mean", target, 0.0)], hwc(mean))
    gt = res.frames.clean_frame
    assert res.mse[("vitas", "prior", "both", 0.0)] == pytest.approx(float(np.mean((hwc(prior) - gt) ** 2)))
    assert not np.array_equal(res.recons[("vitas", "posterior", "both", 0.5)], hwc(posterior))
    other = figures.cvae_reconstruct(m, obs, "prior", 8)
    assert not torch.equal(other, prior)  # the seed picks z
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    figures.cvae_reconstruct(m, obs, "posterior", 7)
    assert torch.equal(torch.rand(1), before)  # the caller's RNG stream is untouched


def test_m3l_reconstruction_is_its_mae_decoder(torch_threads):
    torch_threads(1)
    torch.manual_seed(0)
    spec = ObsSpec(rgb=(2, 16, 16, 3), tactile=(2, 3, 8, 8), proprio=(2, 4))
    m = build_method("m3l", spec, size="small").eval()
    obs = {"rgb": torch.randint(0, 256, (3, 2, 16, 16, 3), dtype=torch.uint8),
           "tactile": torch.randn(3, 2, 3, 8, 8), "proprio": torch.randn(3, 2, 4)}
    img = rgb_stack(obs["rgb"])
    patches = patchify(img, 8)
    torch.testing.assert_close(figures.unpatchify(patches, 8, 6, 16, 16), img, rtol=0, atol=0)
    newest = figures.m3l_newest_frame(patches, 2, 16, 16)
    torch.testing.assert_close(newest, obs["rgb"][:, -1].permute(0, 3, 1, 2) / 255.0)
    with torch.no_grad():  # the training mask ratio and RNG stream: M3L's own image MSE
        tok, img_p, tac_p = m.tokens(obs)
        torch.manual_seed(3)
        want = m.mae_losses(tok, img_p, tac_p)[0]
        torch.manual_seed(3)
        got = figures.m3l_image_patches(m, obs, m.config.mask_ratio)
    assert got.shape == img_p.shape
    torch.testing.assert_close(F.mse_loss(got, img_p), want)
    full = figures.m3l_image_patches(m, obs)  # no mask: deterministic, differs from the masked one
    assert torch.equal(full, figures.m3l_image_patches(m, obs)) and not torch.allclose(full, got)
    g = lambda: torch.Generator().manual_seed(4)
    assert torch.equal(figures.m3l_image_patches(m, obs, 0.5, g()),
                       figures.m3l_image_patches(m, obs, 0.5, g()))


def test_bad_input_is_a_clear_error(runs, tmp_path, capsys, torch_threads):
    torch_threads(1)
    with pytest.raises(ValueError, match=r"nocvae \(method 'vitas-no-cvae'\) has no reconstruction"):
        figures.make_recon_figures([runs["vitas"], runs["nocvae"]], tmp_path)
    with pytest.raises(ValueError, match="unknown task 'no-such-task'"):
        figures.make_recon_figures([runs["vitas"]], tmp_path, task="no-such-task")
    with pytest.raises(ValueError, match="trained on task 'toy-reach', not 'egg-rotate'"):
        figures.make_recon_figures([runs["vitas"]], tmp_path, task="egg-rotate")
    with pytest.raises(ValueError, match="noise level=-0.1 is invalid"):
        figures.make_recon_figures([runs["vitas"]], tmp_path, noise=(0.0, -0.1))
    with pytest.raises(ValueError, match="no valid PPO checkpoint"):
        figures.make_recon_figures([tmp_path], tmp_path / "out")
    assert figures.main(["recon", "--runs", str(runs["nocvae"]), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vitas figures: error: run ") and "vitas-no-cvae" in err
    assert not (tmp_path / "o").exists()  # nothing written
    with pytest.raises(SystemExit) as e:
        figures.main(["recon", "--help"])
    assert e.value.code == 0 and "--steps-into-episode" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:  # registered with the vitas dispatcher
        cli_main(["figures", "--help"])
    assert e.value.code == 0 and "usage: vitas figures" in capsys.readouterr().out
