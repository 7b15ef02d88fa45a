"""The model foundations: blocks, batch sources, the training loop (resume = uninterrupted, log, checkpoints),
the VAE (loss falls, exports), 2-process DDP on CPU."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from clear_data.tables import Dataset
from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_models.nn.blocks import AlphaEmbedder, MixerBlock, PatchEmbed, QueryPool
from clear_models.train.batches import ArrayBatches
from clear_models.train.config import TrainConfig
from clear_models.train.log import read_log
from clear_models.train.loop import train
from clear_models.vae.config import preset
from clear_models.vae.data import Trajectories, TrajectoryCorpus
from clear_models.vae.model import load_encoder
from clear_models.vae.task import VaeTask
from pipelines.cli import main as cli
from tests.conftest import split_logs

REPO = Path(__file__).resolve().parents[1]


def _corpus(n: int = 192, seed: int = 0) -> TrajectoryCorpus:
    """Straight, left and right arcs at a few speeds: enough structure for a VAE to learn in a few steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, 9) * 0.5
    kind = rng.integers(0, 3, n)
    speed = rng.uniform(3, 12, n)
    curvature = np.choose(kind, [np.zeros(n), np.full(n, 0.05), np.full(n, -0.05)])
    s = speed[:, None] * t  # (n, 8)
    heading = curvature[:, None] * s
    safe = np.where(curvature == 0, 1.0, curvature)[:, None]
    x = np.where(curvature[:, None] == 0, s, np.sin(heading) / safe)
    y = np.where(curvature[:, None] == 0, 0.0, (1 - np.cos(heading)) / safe)
    poses = np.stack([x, y, heading], -1).astype(np.float32)
    codes = np.array([MANEUVER_NAMES.index(m) for m in ("straight", "left_turn", "right_turn")])[kind]
    cut = n * 3 // 4
    return TrajectoryCorpus(Trajectories(poses[:cut], codes[:cut], np.zeros(cut, np.int64)),
                            Trajectories(poses[cut:], codes[cut:], np.zeros(n - cut, np.int64)))


def _weights(run_dir: Path) -> bytes:
    return (run_dir / "model.safetensors").read_bytes()


def test_mixer_block_is_the_identity_at_init_and_keeps_shapes():
    torch.manual_seed(0)
    block = MixerBlock(tokens=6, dim=16, token_hidden=12, channel_hidden=32, cond_dim=8)
    x, c = torch.randn(3, 6, 16), AlphaEmbedder(8)(torch.tensor([0.0, 0.5, 1.0]))
    assert c.shape == (3, 8)
    assert torch.equal(block(x, c), x)  # adaLN-Zero: gates start at 0
    with torch.no_grad():
        block.adaLN_modulation[-1].bias.fill_(0.1)
    assert block(x, c).shape == (3, 6, 16) and not torch.equal(block(x, c), x)
    assert PatchEmbed(10, 20, 16)(torch.randn(3, 10, 20)).shape == (3, 10, 16)
    assert QueryPool(4, 16, 2)(torch.randn(3, 10, 16)).shape == (3, 4, 16)


def test_array_batches_resume_at_the_exact_batch():
    arrays = {"x": np.arange(50)}
    full = ArrayBatches(arrays, 8, seed=1)
    full.set_epoch(2)
    expected = [b["x"].tolist() for b in full]
    part = ArrayBatches(arrays, 8, seed=1)
    part.set_epoch(2)
    seen = []
    for batch in part:
        seen.append(batch["x"].tolist())
        part.record(batch)
        if len(seen) == 2:
            break
    resumed = ArrayBatches(arrays, 8, seed=1)
    resumed.load_state_dict(part.state_dict())
    resumed.set_epoch(2)
    assert seen + [b["x"].tolist() for b in resumed] == expected and len(expected) == 6
    ranks = [ArrayBatches(arrays, 4, seed=1, rank=r, world_size=2) for r in (0, 1)]
    for r in ranks:
        r.set_epoch(2)
    together = sorted(v for r in ranks for b in r for v in b["x"].tolist())
    assert len(together) == 48 and len(set(together)) == 48  # disjoint shares


def _train(run_dir: Path, config: TrainConfig, corpus: TrajectoryCorpus):
    torch.manual_seed(config.seed)
    return train(VaeTask(corpus, preset("tiny"), config.seed), config, run_dir, "test", progress=False)


def test_resumed_run_ends_with_the_same_weights_as_an_uninterrupted_one(tmp_path):
    corpus = _corpus()
    config = TrainConfig(epochs=3, batch_size=16, lr=3e-3, warmup_steps=2, log_every=2, checkpoint_every=4)
    whole = _train(tmp_path / "whole", config, corpus)
    assert whole.finished and whole.steps == 27
    stopped = _train(tmp_path / "cut", TrainConfig(**{**config.__dict__, "max_steps": 13}), corpus)  # mid-epoch 2
    assert not stopped.finished and stopped.steps == 13 and not (tmp_path / "cut" / "model.safetensors").exists()
    resumed = _train(tmp_path / "cut", config, corpus)
    assert resumed.resumed_from == 13 and resumed.finished
    assert _weights(tmp_path / "cut") == _weights(tmp_path / "whole")
    _train(tmp_path / "again", config, corpus)
    assert _weights(tmp_path / "again") == _weights(tmp_path / "whole")  # seeded: same weights every time

    log = read_log(tmp_path / "whole" / "train_log.parquet").to_pylist()
    names = {r["name"] for r in log}
    assert {"loss", "reconstruction_m", "kl", "maneuver_ce", "lr", "samples_per_s", "heldout_reconstruction_m"} <= names
    losses = [r["value"] for r in log if r["name"] == "loss"]
    assert losses[-1] < losses[0]  # the VAE learns on a tiny set
    assert (tmp_path / "whole" / "curves.png").stat().st_size > 5000
    heldout = [r["value"] for r in log if r["name"] == "heldout_reconstruction_m"]
    assert len(heldout) == 3 and heldout[-1] < heldout[0]
    metrics = json.loads((tmp_path / "whole" / "metrics.json").read_text())["heldout"]
    assert metrics["heldout_reconstruction_m"] == heldout[-1]
    encoder = load_encoder(tmp_path / "whole")
    assert encoder.encode(torch.from_numpy(corpus.heldout.poses[:5])).shape == (5, preset("tiny").latent_dim)
    assert not any(p.requires_grad for p in encoder.parameters())


def test_train_command_runs_resumes_and_refuses_other_settings(world_dataset, tmp_path, capsys):
    import shutil

    shutil.copytree(world_dataset.root, tmp_path / "ds")
    assert cli(["train", "vae", "--dataset", str(tmp_path / "ds"), "--preset", "tiny"]) == 2  # no splits: refused
    assert "clear-data split" in capsys.readouterr().err
    split_logs(Dataset(tmp_path / "ds"))
    base = ["train", "vae", "--dataset", str(tmp_path / "ds"), "--preset", "tiny", "--batch-size", "4", "--epochs", "2"]
    assert cli(base[:-4] + ["--batch-size", "100000"]) == 2  # fails before its first step ...
    err = capsys.readouterr().err
    assert "no full batch" in err and err.count("models/vae/default") <= 1, err
    assert not (tmp_path / "ds" / "models" / "vae" / "default").exists()  # ... and leaves nothing that blocks the next
    assert cli(base + ["--max-steps", "3"]) == 0
    assert "stopped (resume by rerunning)" in capsys.readouterr().out
    assert cli(base) == 0 and "done after" in capsys.readouterr().out
    assert cli(base) == 0 and "already trained" in capsys.readouterr().out
    assert cli(base[:-1] + ["3"]) == 2  # other settings, same run name
    run = tmp_path / "ds" / "models" / "vae" / "default"
    for name in ("latents.png", "confusion.png", "encoder.safetensors", "encoder.json", "model.safetensors"):
        assert (run / name).is_file(), name
    assert cli(["sql", "--dataset", str(tmp_path / "ds"), "SELECT count(*) FROM train_log WHERE name = 'loss'"]) == 0


def test_two_process_ddp_on_cpu_matches_one_process(world_dataset, tmp_path):
    import shutil

    shutil.copytree(world_dataset.root, tmp_path / "ds")
    split_logs(Dataset(tmp_path / "ds"))
    common = ["train", "vae", "--dataset", str(tmp_path / "ds"), "--preset", "tiny", "--epochs", "2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    ddp = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          "-m", "pipelines.cli", *common, "--batch-size", "8", "--name", "ddp"],
                         capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    assert cli(common + ["--batch-size", "16", "--name", "single"]) == 0  # the same batches, in one process
    from safetensors.torch import load_file

    a = load_file(str(tmp_path / "ds" / "models" / "vae" / "ddp" / "model.safetensors"))
    b = load_file(str(tmp_path / "ds" / "models" / "vae" / "single" / "model.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize("bad", [{"epochs": 0}, {"lr": -1.0}, {"min_lr_ratio": 2.0}])
def test_train_config_refuses_nonsense(bad):
    from clear_data.errors import ConfigError

    with pytest.raises(ConfigError):
        TrainConfig(**bad)
