"""--device / --dtype (clear_models.device): CPU float32 keeps the bits it had before devices existed, bf16
autocast changes the run, a GPU that is not there is one line and exit 2 for every command that runs a network."""

from __future__ import annotations

import hashlib

import pytest
import torch

from clear_models.device import Placement, to_device
from clear_models.train.config import TrainConfig
from pipelines.cli import main as cli
from tests.test_train import _corpus, _train

# sha256 over (name, bytes) of the tiny VAE's weights after the run below, recorded at main bab75a4 — before
# the loop knew about devices — on torch 2.13.0+cpu (other builds may round differently: skipped there).
BEFORE_DEVICES = "55b659b83f66c65d7bfa67ac0be6887d913bba19fb411b874ed34c634d7b532b"
RECORDED_ON = "2.13.0+cpu"


def _run(tmp_path, **where):
    from safetensors.torch import load_file

    config = TrainConfig(epochs=2, batch_size=16, lr=3e-3, warmup_steps=2, log_every=2, **where)
    result = _train(tmp_path, config, _corpus())
    weights = load_file(str(tmp_path / "model.safetensors"))
    h = hashlib.sha256()
    for name in sorted(weights):
        h.update(name.encode())
        h.update(weights[name].contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return result, h.hexdigest()


@pytest.mark.skipif(torch.__version__ != RECORDED_ON, reason=f"digest recorded on torch {RECORDED_ON}")
def test_cpu_float32_gives_the_bits_of_the_loop_before_devices(tmp_path):
    _, default = _run(tmp_path / "default")
    _, explicit = _run(tmp_path / "explicit", device="cpu", dtype="float32")
    assert default == explicit == BEFORE_DEVICES


def test_bfloat16_autocast_trains_and_changes_the_weights(tmp_path):
    result, bf16 = _run(tmp_path / "bf16", dtype="bfloat16")
    _, fp32 = _run(tmp_path / "fp32")
    losses = [r["value"] for r in result.log if r["name"] == "loss"]
    assert bf16 != fp32 and all(torch.isfinite(torch.tensor(losses))) and losses[-1] < losses[0]
    from safetensors.torch import load_file

    assert {v.dtype for v in load_file(str(tmp_path / "bf16" / "model.safetensors")).values()} == {torch.float32}


def test_placement_names_and_moves_nothing_on_cpu():
    batch = {"x": torch.ones(2), "tokens": ["a", "b"]}
    assert to_device(batch, "cpu") is batch
    from clear_data.errors import ConfigError

    for bad in ("gpu", "cuda:x", "tpu"):
        with pytest.raises(ConfigError, match="expected cpu, cuda or cuda:N"):
            Placement(bad)
    with pytest.raises(ConfigError, match="--dtype float16"):
        Placement("cpu", "float16")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("command", [
    ["train", "vae"], ["train", "decoder"], ["train", "scorer"], ["train", "scheduler"], ["train", "llm"],
    ["plan", "--out", "x.parquet"], ["pools", "--generator", "clear-decoder"], ["features", "--encoder", "vjepa2"],
    ["llm-features", "--checkpoint", "."]])
def test_cuda_without_a_gpu_is_one_line_and_exit_2(command, tmp_path, capsys):
    assert cli([*command, "--dataset", str(tmp_path / "none"), "--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--device cuda: CUDA is not available on this machine" in err[0], err


def test_weight_files_follow_the_umask(tmp_path):
    import os
    import stat

    from clear_models.train.checkpoint import TrainingState, export_model, save_checkpoint

    old = os.umask(0o022)
    try:
        model = torch.nn.Linear(2, 2)
        export_model(tmp_path, model, {"model": "test"})
        optimizer = torch.optim.AdamW(model.parameters())
        model(torch.ones(1, 2)).sum().backward()
        optimizer.step()
        save_checkpoint(tmp_path, model, optimizer, TrainingState(1, 0, {}, {}, []), None)
    finally:
        os.umask(old)
    files = [tmp_path / "model.safetensors", *(tmp_path / "checkpoint").glob("*.safetensors")]
    assert len(files) == 4
    assert {stat.S_IMODE(p.stat().st_mode) for p in files} == {0o644}
