"""The CLEAR decoder: shapes and determinism, each term of the drift objective on hand-made numbers,
training from the tables, Figure 2, and the decoder as a pool generator that sees only planner inputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from clear_data.errors import ConfigError
from clear_data.pools.inputs import EGO_DIM, PlannerScene, read_planner_scenes
from clear_data.trajectory.pca import fit_pca
from clear_models.data.batch import PlannerInputs
from clear_models.decoder.config import DriftConfig, preset
from clear_models.decoder.drift import attraction, drift_loss, drift_target, repulsion, soft_assignment, trajectory_l1, wta_loss
from clear_models.decoder.model import ClearDecoder
from pipelines.cli import main as cli


def _basis():
    rng = np.random.default_rng(0)
    t = np.arange(1, 9) * 0.5
    speed, curve = rng.uniform(2, 12, 300), rng.uniform(-0.05, 0.05, 300)
    heading = curve[:, None] * speed[:, None] * t
    poses = np.stack([speed[:, None] * t, 0.5 * curve[:, None] * (speed[:, None] * t) ** 2, heading], -1)
    return fit_pca(poses, n_components=4)


def _inputs(b: int = 3, tokens: int = 6, dim: int = 10, seed: int = 0) -> PlannerInputs:
    g = torch.Generator().manual_seed(seed)
    command = torch.zeros(b, 4)
    command[:, 1] = 1
    return PlannerInputs(torch.randn(b, tokens, dim, generator=g), torch.randn(b, EGO_DIM, generator=g), command)


def test_decoder_shapes_start_at_the_pca_mean_and_repeat_per_seed():
    basis = _basis()
    torch.manual_seed(0)
    model = ClearDecoder(preset("tiny"), 6, 10, basis)
    inputs, alpha = _inputs(), torch.tensor([0.0, 0.5, 1.0])
    noise = torch.randn(3, 5, model.config.noise_dim, generator=torch.Generator().manual_seed(1))
    out = model(inputs, alpha, noise)
    assert out.poses.shape == (3, 5, 8, 3) and out.features.shape == (3, 5, 32) and out.coefficients.shape == (3, 5, 4)
    mean = model.pca.decode(torch.zeros(1, 4))[0]  # zero-initialised final layer: every candidate is the PCA mean
    assert torch.allclose(out.poses, mean.expand_as(out.poses), atol=1e-5)
    torch.manual_seed(0)
    twin = ClearDecoder(preset("tiny"), 6, 10, basis)
    with torch.no_grad():  # move off the mean so candidates differ, then check determinism
        for m in (model, twin):
            for p in m.final.parameters():
                p.add_(0.1)
    a, b = model(inputs, alpha, noise), twin(inputs, alpha, noise)
    assert torch.equal(a.poses, b.poses)
    assert a.poses[0].std(dim=0).sum() > 0  # noise makes the N candidates of a scene differ
    assert not torch.equal(a.poses[0], model(inputs, alpha, torch.randn_like(noise)).poses[0])


def test_soft_assignment_attraction_and_repulsion_on_hand_made_codes():
    z = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]])  # (1, 3, 2)
    positives = torch.tensor([[[0.1, 0.0], [10.0, 0.1], [99.0, 99.0]]])  # third is padding
    mask = torch.tensor([[True, True, False]])
    w = soft_assignment(z, positives, mask, temperature=1.0)
    assert torch.allclose(w.sum(-1), torch.ones(1, 3)) and w[0, :, 2].max() == 0
    assert w[0, 0, 0] > 0.99 and w[0, 1, 1] > 0.99  # each code goes to its nearest positive
    expert = torch.tensor([[4.0, 4.0]])
    has = mask.any(dim=1)
    a0 = attraction(w, positives, expert, torch.tensor([0.0]), has)
    a1 = attraction(w, positives, expert, torch.tensor([1.0]), has)
    assert torch.allclose(a0[0, 0], positives[0, 0], atol=0.05) and torch.allclose(a1, expert.expand(1, 3, 2))
    half = attraction(w, positives, expert, torch.tensor([0.5]), has)
    assert torch.allclose(half, 0.5 * a0 + 0.5 * a1)
    none = attraction(soft_assignment(z, positives, ~mask & False, 1.0), positives, expert, torch.tensor([0.0]),
                      torch.tensor([False]))
    assert torch.allclose(none, expert.expand(1, 3, 2))  # no positives: the expert stands in
    r = repulsion(z)
    assert torch.allclose(r[0, 0], torch.tensor([5.0, 5.0])) and torch.allclose(r[0, 1], torch.tensor([0.0, 5.0]))


def test_both_drift_targets_and_the_loss():
    z = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]], requires_grad=True)
    a = torch.tensor([[[2.0, 2.0], [2.0, 2.0]]])
    r = repulsion(z)  # [[3, 4], [1, 2]]
    paper, drifting = drift_target(z, a, r, "paper"), drift_target(z, a, r, "drifting")
    assert torch.allclose(paper, torch.tensor([[[-1.0, -2.0], [1.0, 0.0]]]))
    assert torch.allclose(drifting, torch.tensor([[[0.0, 0.0], [4.0, 4.0]]]))
    assert not paper.requires_grad and not drifting.requires_grad  # sg(·)
    loss = drift_loss(z, drifting)
    assert torch.isclose(loss, torch.tensor((1 + 4 + 1 + 0) / 2))
    loss.backward()
    assert torch.allclose(z.grad, (z.detach() - drifting))  # d/dz of mean_i ||z_i - V_i||^2 over 2 candidates
    with pytest.raises(ConfigError, match="drift target must be one of"):
        DriftConfig(target="other")


def test_the_drift_field_vanishes_on_distinct_targets_and_spreads_collapsed_candidates():
    from clear_models.decoder.drift import drift_field

    g = torch.Generator().manual_seed(0)
    positives = torch.randn(2, 3, 4, generator=g) * 5  # (B, P, Z): three distinct positives per scene
    mask, expert, zero = torch.ones(2, 3, dtype=torch.bool), torch.randn(2, 4, generator=g), torch.zeros(2)
    assert drift_field(positives.clone(), positives, mask, expert, zero, 0.3).abs().max() < 1e-5  # the fixed point
    at_expert = expert[:, None].repeat(1, 3, 1)
    assert drift_field(at_expert, positives, mask, expert, torch.ones(2), 0.3).abs().max() < 1e-5  # α = 1: the expert
    half = drift_field(at_expert, positives, mask, expert, torch.full((2,), 0.5), 0.3)
    assert half.norm(dim=-1).min() > 0.1  # α = 0.5: its targets are halfway, so candidates on the expert move
    z = positives[:, :1].repeat(1, 3, 1) + 0.01 * torch.randn(2, 3, 4, generator=g)  # collapsed on one positive
    for _ in range(300):
        z = z + 0.5 * drift_field(z, positives, mask, expert, zero, 0.3)
    nearest = torch.cdist(z, positives).argmin(dim=-1)  # (B, N)
    assert all(sorted(row) == [0, 1, 2] for row in nearest.tolist())  # one candidate on each positive
    assert torch.cdist(z, positives).min(dim=-1).values.max() < 1e-3
    no_positives = drift_field(z, positives, torch.zeros(2, 3, dtype=torch.bool), expert, zero, 0.3)
    assert torch.isfinite(no_positives).all()  # a scene without positives is drawn to the expert


def test_pool_geometry_counts_the_positives_some_candidate_covers():
    from clear_models.decoder.task import pool_geometry

    candidates = np.zeros((1, 2, 8, 3))
    candidates[0, 1, :, 0] = np.arange(8)  # (S, N, 8, 3): standing still, and 1 m/step ahead
    positives = np.zeros((1, 3, 8, 3))
    positives[0, 1, :, 0] = np.arange(8) + 0.5  # 0.5 m from the second candidate: covered
    positives[0, 2, :, 1] = 5.0  # 5 m to the side of both: not covered
    figures = pool_geometry(candidates, candidates[:, 0], positives, np.ones((1, 3), bool))
    assert figures == {"diversity_m": 3.5, "ade_m": 1.75, "min_ade_m": 0.0, "positives_covered": 2.0}
    assert pool_geometry(candidates, candidates[:, 0], positives, np.array([[True, False, True]]))["positives_covered"] == 1


def test_wta_gives_the_gradient_to_the_closest_candidate_only():
    expert = torch.zeros(1, 8, 3)
    expert[..., 0] = torch.arange(1, 9) * 1.0
    cands = expert[:, None].repeat(1, 3, 1, 1) + torch.tensor([3.0, 0.5, 2.0])[None, :, None, None] * torch.tensor([0, 1.0, 0])
    cands.requires_grad_(True)
    l1 = trajectory_l1(cands, expert)
    assert torch.allclose(l1, torch.tensor([[3.0, 0.5, 2.0]]))
    loss = wta_loss(cands, expert, torch.tensor([0.5]))
    assert torch.isclose(loss, torch.tensor(0.25))
    loss.backward()
    moved = cands.grad.abs().sum(dim=(2, 3))[0]
    assert moved[1] > 0 and moved[0] == 0 and moved[2] == 0
    assert wta_loss(cands, expert, torch.tensor([0.0])) == 0  # α = 0: diversity only


def test_planner_scene_has_no_field_for_the_future():
    names = {f.name for f in dataclasses.fields(PlannerScene)}
    assert names == {"scene_token", "features", "ego", "command"}
    assert "expert" not in {f.name for f in dataclasses.fields(PlannerInputs)}


def test_decoder_job_logs_its_loss_reports_every_alpha_and_draws_figure2(model_dataset):
    """What the fixture's two tiny epochs on one generative log can show (six steps: too few for the loss to fall
    reliably or to beat constant velocity; the README's figures are the claim): a finite loss at the logged steps,
    validation figures for every α beside constant velocity's, Figure 2 drawn."""
    from clear_models.train.log import read_log

    run = model_dataset.root / "models" / "decoder" / "default"
    log = [r for r in read_log(run / "train_log.parquet").to_pylist() if r["name"] == "loss"]
    steps = json.loads((run / "metrics.json").read_text())["steps"]
    assert log and log[-1]["step"] == steps and all(np.isfinite(r["value"]) for r in log)
    metrics = json.loads((run / "metrics.json").read_text())["heldout"]
    for alpha in ("0", "1"):
        for name in ("diversity_m", "ade_m", "min_ade_m"):
            assert np.isfinite(metrics[f"heldout_a{alpha}_{name}"])
    assert metrics["heldout_constant_velocity_ade_m"] > 0
    assert (run / "figure2.png").stat().st_size > 10_000 and len(list((run / "figure2").glob("eval_*.npz"))) == 2
    meta = json.loads((run / "model.json").read_text())
    assert meta["features"]["encoder"] == "bev" and meta["drift"]["target"] == "field"


def test_a_stopped_and_resumed_decoder_run_ends_with_the_fixture_runs_weights(model_dataset, tmp_path):
    """The same settings as the fixture's run, stopped mid-epoch 2 and resumed in a second process call: the
    weights are those of the uninterrupted run (so also a rerun's), byte for byte."""
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(model_dataset.root, root)
    runs = root / "models" / "decoder"
    steps = json.loads((runs / "default" / "metrics.json").read_text())["steps"]
    tiny = ["train", "decoder", "--dataset", str(root), "--preset", "tiny", "--batch-size", "8", "--epochs", "2", "--name", "cut"]
    assert cli(tiny + ["--max-steps", str(steps // 2 + 1)]) == 0
    assert not (runs / "cut" / "model.safetensors").exists()
    assert cli(tiny) == 0
    assert (runs / "cut" / "model.safetensors").read_bytes() == (runs / "default" / "model.safetensors").read_bytes()


def test_clear_decoder_generates_pools_from_planner_inputs_only(model_dataset, tmp_path):
    import shutil

    from clear_data.navsim.stage import log_shards
    from clear_data.tables import Dataset
    from clear_models.decoder.generator import SPEC, ClearDecoderGenerator

    root = tmp_path / "ds"
    shutil.copytree(model_dataset.root, root)
    dataset = Dataset(root)
    generator = SPEC.build(dataset, {})
    assert isinstance(generator, ClearDecoderGenerator) and len(generator.checkpoint) == 64
    assert generator.trained_logs == {sorted(log_shards(dataset))[0]}  # generative logs only
    log, (split, _) = sorted(log_shards(dataset).items())[1]  # a log it never trained on
    scenes = SPEC.read_scenes(dataset, split, log, generator)
    scene = next(iter(scenes.values()))
    assert isinstance(scene, PlannerScene) and scene.features.shape == (64, 576)
    a, b = generator.generate(scene, 0.5, 16, seed=3), generator.generate(scene, 0.5, 16, seed=3)
    assert np.array_equal(a.poses, b.poses) and a.poses.shape == (16, 8, 3) and a.latent.shape == (16, 4)
    assert generator.decode(scene, 0.5, 16, seed=3).features.shape == (1, 16, 32)  # F_traj, regenerated on demand
    assert not np.array_equal(a.poses, generator.generate(scene, 0.5, 16, seed=4).poses)
    config = root / "grid.toml"
    config.write_text("[grid]\nalphas = [0.0, 1.0]\nsizes = [4]\n")
    assert cli(["pools", "--dataset", str(root), "--generator", "clear-decoder", "--config", str(config),
                "--scenes", f"log_name = '{log}'"]) == 0
    rows = dataset.read("candidates", filter=None).to_pandas()
    ours = rows[rows["generator"] == "clear-decoder"]
    assert len(ours) == len(scenes) * 2 * 4 and set(ours["checkpoint"]) == {generator.checkpoint}
    assert ours["pdms"].notna().all()
    assert dataset.manifest()["stages"]["pools_clear-decoder"]["generator"]["checkpoint"] == generator.checkpoint
    # everything it needs is in the PlannerScene: one rebuilt by hand from its three arrays gives the same pool
    by_hand = PlannerScene("by-hand", scene.features.copy(), scene.ego.copy(), scene.command.copy())
    assert np.array_equal(generator.generate(by_hand, 0.5, 16, seed=3).poses, a.poses)
    assert read_planner_scenes(dataset, split, log)[scene.scene_token].features is None  # without an encoder: none


@pytest.mark.parametrize("name", ["vocabulary", "constant-velocity"])
def test_baseline_generators_run_through_the_pool_job(pipeline_dataset, tmp_path, name):
    import shutil

    from clear_data.tables import Dataset

    root = tmp_path / "ds"
    shutil.copytree(pipeline_dataset.root, root)
    config = root / "grid.toml"
    config.write_text("[grid]\nalphas = [0.5]\nsizes = [4]\n")
    assert cli(["pools", "--dataset", str(root), "--generator", name, "--config", str(config),
                "--figures", str(tmp_path / "figures")]) == 0
    assert (tmp_path / "figures" / "pools_compare.png").stat().st_size > 10_000  # beside drift-pca's pools
    rows = Dataset(root).read("candidates").to_pandas()
    ours = rows[rows["generator"] == name]
    assert len(ours) == rows["scene_token"].nunique() * 4 and ours["pdms"].between(0, 1).all()
    if name == "constant-velocity":
        first = np.stack(ours.sort_values(["scene_token", "candidate_index"])["poses"].iloc[0])
        assert np.allclose(first[:, 1:], 0) and np.all(np.diff(first[:, 0]) >= 0)
