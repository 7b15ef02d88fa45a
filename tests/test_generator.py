"""The generator interface and drift-pca: shapes, determinism, the attraction rule at its extremes,
the P = 0 fallback, diversity shrinking with α, the progress bound, parameters, the scheme grid and its seeds."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from clear_data.errors import ConfigError, ShapeError
from clear_data.pools import DriftPcaConfig, DriftPcaGenerator, OracleScene, SchemeGrid, scheme_geometry, scheme_seed
from clear_data.pools.drift_pca import config_from
from clear_data.pools.schemes import Scheme
from clear_data.trajectory.kinematic import sample_trajectories
from clear_data.trajectory.pca import decode, encode, fit_pca


@pytest.fixture(scope="module")
def basis():
    return fit_pca(sample_trajectories(1500, seed=11).poses, n_components=6)


@pytest.fixture(scope="module")
def scene():
    poses = sample_trajectories(40, seed=5).poses
    moving = poses[np.abs(poses[:, -1, 0]) > 5.0]
    return OracleScene("scene_a", moving[0], moving[1:9])


def _generator(basis, **cfg) -> DriftPcaGenerator:
    return DriftPcaGenerator(basis, DriftPcaConfig(**cfg))


def test_shapes_and_features(basis, scene):
    out = _generator(basis).generate(scene, 0.3, 50, seed=1)
    assert out.poses.shape == (50, 8, 3) and out.anchor.shape == (50,) and out.latent.shape == (50, basis.n_components)
    assert out.anchor.dtype == np.int64 and out.anchor.min() >= 0 and out.anchor.max() < scene.num_positives
    np.testing.assert_allclose(decode(out.latent, basis), out.poses)  # the latent is what was decoded


def test_same_seed_same_bits_other_seed_differs(basis, scene):
    gen = _generator(basis)
    a, b = gen.generate(scene, 0.4, 64, seed=123), gen.generate(scene, 0.4, 64, seed=123)
    assert a.poses.tobytes() == b.poses.tobytes() and a.anchor.tobytes() == b.anchor.tobytes()
    assert not np.array_equal(a.poses, gen.generate(scene, 0.4, 64, seed=124).poses)


def test_alpha_one_without_noise_is_the_expert(basis, scene):
    out = _generator(basis, noise_min=0.0).generate(scene, 1.0, 16, seed=0)
    expert = decode(encode(scene.expert[None], basis), basis)  # (1, 8, 3) its reconstruction
    np.testing.assert_allclose(out.poses, np.broadcast_to(expert, out.poses.shape), atol=1e-9)


def test_alpha_zero_without_noise_lands_on_the_assigned_positive(basis, scene):
    out = _generator(basis, noise_max=0.0, noise_min=0.0).generate(scene, 0.0, 32, seed=3)
    positives = encode(scene.positives, basis)
    np.testing.assert_allclose(out.latent, positives[out.anchor], atol=1e-9)


def test_temperature_controls_the_soft_assignment(basis, scene):
    hot = _generator(basis, temperature=1e6).generate(scene, 0.0, 4000, seed=9)
    counts = np.bincount(hot.anchor, minlength=scene.num_positives)
    assert counts.min() > 0.6 * 4000 / scene.num_positives  # ≈ uniform over the positives
    cold = _generator(basis, temperature=1e-6)
    out = cold.generate(scene, 0.0, 200, seed=9)
    rng = np.random.default_rng(9)  # the generator's first draw: the prior sample
    std = np.sqrt(basis.explained_variance)
    draw = rng.standard_normal((200, basis.n_components)) * std
    c_pos = encode(scene.positives, basis)
    nearest = np.argmin((((draw[:, None] - c_pos[None]) / std) ** 2).mean(-1), axis=1)
    np.testing.assert_array_equal(out.anchor, nearest)  # τ → 0: the positive nearest the draw


def test_no_positives_falls_back_to_the_jittered_expert(basis, scene):
    bare = OracleScene("scene_b", scene.expert, np.zeros((0, 8, 3)))
    gen = _generator(basis)
    low, high = gen.generate(bare, 0.0, 64, seed=2), gen.generate(bare, 1.0, 64, seed=2)
    assert (low.anchor == -1).all() and (high.anchor == -1).all()
    c_gt = encode(scene.expert[None], basis)
    std = np.sqrt(basis.explained_variance)
    spread_low = np.abs((low.latent - c_gt) / std).mean()
    spread_high = np.abs((high.latent - c_gt) / std).mean()
    assert 0.0 < spread_high < spread_low < 0.2  # around the expert, tighter as α → 1


def test_low_alpha_more_diverse_high_alpha_closer_to_expert(basis, scene):
    gen = _generator(basis)
    alphas = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    poses = np.concatenate([gen.generate(scene, a, 64, seed=i).poses for i, a in enumerate(alphas)])
    sizes = np.full(len(alphas), 64)
    diversity, distance = scheme_geometry(poses, scene.expert, np.repeat(np.arange(len(alphas)), 64), sizes)
    assert (np.diff(diversity) < 0).all() and (np.diff(distance) < 0).all()
    assert diversity[0] > 5 * diversity[-1] and distance[0] > 5 * distance[-1]


def test_bad_requests_raise_named_errors(basis, scene):
    gen = _generator(basis)
    with pytest.raises(ConfigError, match="alpha"):
        gen.generate(scene, 1.5, 4, seed=0)
    with pytest.raises(ConfigError, match="n must"):
        gen.generate(scene, 0.5, 0, seed=0)
    with pytest.raises(ConfigError, match="temperature"):
        DriftPcaConfig(temperature=0.0)
    with pytest.raises(ShapeError, match="expert"):
        OracleScene("x", np.zeros((7, 3)), np.zeros((0, 8, 3)))


def test_parameters_come_from_the_config_table_and_unknowns_are_refused():
    assert config_from({"temperature": 2}).temperature == 2.0
    assert config_from({}) == DriftPcaConfig()
    with pytest.raises(ConfigError, match="unknown parameters"):
        config_from({"temprature": 1.0})
    from pipelines.pools import GENERATORS

    assert set(GENERATORS) >= {"drift-pca"}


def test_candidates_stay_within_the_attractors_forward_span(basis):
    """A scene whose attractors all stop: at α = 0 the noise would send candidates backwards."""
    stop = np.zeros((8, 3))
    stop[:, 0] = np.linspace(0.05, 0.4, 8)
    creeping = np.stack([stop + [dx, dy, 0.0] for dx, dy in ((0.0, 0.2), (0.3, -0.2), (0.6, 0.0))])
    scene = OracleScene("stopping", stop, creeping)
    gen = _generator(basis, noise_max=0.5, progress_margin_m=1.0)
    out = gen.generate(scene, 0.0, 512, seed=4)
    final = out.poses[:, -1, 0]
    span = decode(encode(np.concatenate([creeping, stop[None]]), basis), basis)[:, -1, 0]
    assert final.min() >= span.min() - 1.0 - 1e-9 and final.max() <= span.max() + 1.0 + 1e-9
    free = _generator(basis, noise_max=0.5, progress_margin_m=1e9).generate(scene, 0.0, 512, seed=4)
    assert (free.poses[:, -1, 0] < span.min() - 1.0).any()  # without the bound some would reverse


def test_default_grid_is_18_schemes_of_2016_candidates_cheapest_first():
    grid = SchemeGrid()
    schemes = grid.schemes
    assert grid.num_schemes == 18 and grid.total_candidates == 2016
    assert [s.scheme_id for s in schemes] == list(range(18))
    assert [(s.n, s.alpha) for s in schemes] == sorted((s.n, s.alpha) for s in schemes)
    with pytest.raises(ConfigError):
        SchemeGrid(alphas=(0.5, 0.2))
    with pytest.raises(ConfigError):
        SchemeGrid(sizes=(0, 4))


def test_scheme_seeds_are_stable_hashes():
    s = Scheme(3, 0.6, 16)
    seed = scheme_seed(0, "drift-pca", "abc", s)
    assert seed == scheme_seed(0, "drift-pca", "abc", Scheme(99, 0.6, 16))  # the id does not matter, (α, N) do
    assert 0 <= seed < 2**63
    others = {scheme_seed(1, "drift-pca", "abc", s), scheme_seed(0, "drift-pca", "abd", s),
              scheme_seed(0, "drift-pca", "abc", Scheme(3, 0.8, 16)), scheme_seed(0, "drift-pca", "abc", Scheme(3, 0.6, 64))}
    assert seed not in others and len(others) == 4
    assert seed == 1582072530012639766  # pinned: SHA-256, never the salted built-in hash
    key = "\x1f".join(("clear-data/pools/v1", "0", "drift-pca", "abc", (0.6).hex(), "16")).encode()
    assert seed == int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 1
