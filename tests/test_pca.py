"""PCA basis: bounded held-out error, wrap-safe headings, numpy == torch, the stage's table round-trips."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from clear_data.errors import NoDataError, ShapeError
from clear_data.trajectory.kinematic import sample_trajectories
from clear_data.trajectory.pca import decode, encode, fit_pca, pose_features, reconstruction_errors, unwrap_headings, wrap_angle
from clear_models.nn.pca_codec import PcaCodec


@pytest.fixture(scope="module")
def train():
    return sample_trajectories(6000, seed=1).poses


@pytest.fixture(scope="module")
def heldout():
    return sample_trajectories(2000, seed=2).poses


def test_variance_target_picks_smallest_count(train):
    basis = fit_pca(train, variance_target=0.995)
    ratio = basis.explained_variance_ratio
    assert ratio.sum() >= 0.995 and ratio[:-1].sum() < 0.995
    assert (np.diff(basis.explained_variance) <= 0).all()
    np.testing.assert_allclose(basis.components @ basis.components.T, np.eye(basis.n_components), atol=1e-12)


def test_heldout_error_bounded(train, heldout):
    coarse = reconstruction_errors(heldout, fit_pca(train, variance_target=0.995))
    assert coarse.mean_waypoint_m < 0.5 and coarse.mean_heading_deg < 3.0
    fine = reconstruction_errors(heldout, fit_pca(train, n_components=12))
    assert fine.mean_waypoint_m < 0.05 and fine.max_waypoint_m < 1.5
    assert fine.mean_heading_deg < 0.3 and fine.max_heading_deg < 8.0
    full = reconstruction_errors(heldout, fit_pca(train, n_components=24))
    assert full.max_waypoint_m < 1e-9 and full.max_heading_deg < 1e-9


def u_turns(n: int = 50) -> np.ndarray:
    """Left U-turns whose raw headings jump from ≈ +π to ≈ −π mid-trajectory."""
    t = np.arange(1, 9) * 0.5
    radius = np.linspace(5.0, 7.0, n)[:, None]
    angle = 5.0 * t / radius  # (n, 8), ends past π
    poses = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle)), wrap_angle(angle)], axis=-1)
    assert (np.abs(np.diff(poses[..., 2], axis=1)) > 5.0).any()
    return poses


def test_heading_wrap_cannot_hurt(train):
    turns = u_turns()  # not in the training set
    theta = unwrap_headings(turns[..., 2])
    assert np.abs(np.diff(theta, axis=1)).max() < 1.0  # continuous after unwrapping
    basis = fit_pca(train, n_components=6)
    err = reconstruction_errors(turns, basis)
    assert err.max_heading_deg < 10.0 and err.max_waypoint_m < 1.5
    # the same fit on raw, wrapped headings (same 10 m/rad scale) has to reproduce a 2π jump and cannot
    def raw(p):
        f = p.copy()
        f[..., 2] *= basis.heading_scale_m
        return f.reshape(len(p), -1)

    mean = raw(train).mean(0)
    _, _, vt = np.linalg.svd(raw(train) - mean, full_matrices=False)
    rec = ((raw(turns) - mean) @ vt[:6].T @ vt[:6] + mean).reshape(turns.shape)
    naive = np.degrees(np.abs(wrap_angle(rec[..., 2] / basis.heading_scale_m - turns[..., 2]))).max()
    assert naive > 45.0


def test_numpy_and_torch_agree(train, heldout):
    basis = fit_pca(train, variance_target=0.995)
    coeffs = encode(heldout, basis)
    poses = decode(coeffs, basis)
    codec64 = PcaCodec(basis, torch.float64)
    c64 = codec64.encode(torch.from_numpy(heldout))
    np.testing.assert_allclose(c64.numpy(), coeffs, atol=1e-9)
    p64 = codec64.decode(torch.from_numpy(coeffs)).numpy()
    np.testing.assert_allclose(p64[..., :2], poses[..., :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(p64[..., 2] - poses[..., 2]), 0.0, atol=1e-9)
    codec32 = PcaCodec(basis)  # float32 default
    p32 = codec32(torch.from_numpy(coeffs).float())
    assert p32.dtype == torch.float32
    np.testing.assert_allclose(p32.numpy()[..., :2], poses[..., :2], atol=1e-3)


def test_torch_decoder_is_differentiable_and_frozen(train):
    basis = fit_pca(train, n_components=6)
    codec = PcaCodec(basis, torch.float64)
    assert not list(codec.parameters())  # buffers only: nothing to train
    coeffs = torch.randn(3, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: codec.decode(c, wrap=False), (coeffs,))
    target = torch.from_numpy(train[:3])
    loss = ((codec(coeffs)[..., :2] - target[..., :2]) ** 2).sum()
    loss.backward()
    assert coeffs.grad is not None and torch.isfinite(coeffs.grad).all() and coeffs.grad.abs().sum() > 0


def test_bad_inputs():
    poses = sample_trajectories(10, seed=0).poses
    with pytest.raises(ShapeError):
        fit_pca(poses, n_components=40)
    with pytest.raises(ShapeError):
        fit_pca(poses, variance_target=1.5)
    basis = fit_pca(poses, n_components=3)
    with pytest.raises(ShapeError):
        decode(np.zeros((2, 4)), basis)
    with pytest.raises(ShapeError):
        PcaCodec(basis).encode(torch.zeros(2, 7, 3))
    assert pose_features(poses).shape == (10, 24)


def test_stage_fits_on_generative_logs_and_measures_on_validation_logs(set_a_dataset, tmp_path):
    from clear_data.splits import read_splits
    from clear_data.tables import Dataset
    from clear_data.trajectory.experts import read_expert_futures
    from clear_data.trajectory.tables import load_basis
    from pipelines.pca import PcaConfig, run
    from pipelines.split import SplitConfig
    from pipelines.split import run as split

    root = tmp_path / "ds"
    shutil.copytree(set_a_dataset.root, root)
    dataset = Dataset(root)
    with pytest.raises(NoDataError, match="clear-data split"):
        run(PcaConfig(root))
    split(SplitConfig(root))
    roles = read_splits(dataset)
    summary = run(PcaConfig(root))
    generative = read_expert_futures(dataset, logs=roles.logs("generative"))
    validation = read_expert_futures(dataset, logs=roles.logs("validation"))
    assert (summary.n_train, summary.n_heldout) == (len(generative), len(validation)) and summary.n_heldout > 0
    row = dataset.read("pca_basis").to_pylist()
    assert len(row) == 1 and row[0]["n_components"] == summary.n_components
    assert row[0]["heldout_max_waypoint_error_m"] == summary.heldout.max_waypoint_m
    assert row[0]["heldout_max_waypoint_error_m"] == reconstruction_errors(validation.poses, load_basis(dataset)).max_waypoint_m
    refit = fit_pca(generative.poses, variance_target=0.995)
    basis = load_basis(dataset)
    assert basis.components.tobytes() == refit.components.tobytes() and basis.mean.tobytes() == refit.mean.tobytes()
    path = dataset.files("pca_basis")[0]
    first = path.read_bytes()
    assert run(PcaConfig(root)).train is None and path.read_bytes() == first  # current: not redone
    dataset.retract("pca", "basis")
    assert not path.exists() and run(PcaConfig(root)).train is not None
    assert path.read_bytes() == first  # fitted again from the same inputs: the same bytes
    fixed = run(PcaConfig(root, n_components=2))
    assert fixed.n_components == 2 and dataset.read("pca_basis").column("variance_target").null_count == 1


