"""Design distribution: score-function update on a toy return with a known best design."""
import numpy as np
import pytest

from origami_ros.coopt import DesignDistribution


def test_moves_to_known_optimum_and_shrinks():
    best = np.array([0.5, -0.5, 0.2, -0.8])          # normalised coordinates
    dist = DesignDistribution(4, lr=0.03, seed=0)
    std0 = dist.std.copy()
    for _ in range(400):
        z, S = dist.sample(64)
        zc = dist.to_normalised(S)                   # what the simulator saw (clipped)
        R = -np.sum((zc - best) ** 2, axis=1)
        dist.update(z, R)
    assert np.abs(dist.mean_np - best).max() < 0.1
    assert np.all(dist.std < 0.5 * std0)
    np.testing.assert_allclose(dist.mode(), dist.to_stiffness(best), atol=0.12)


def test_samples_clipped_logprob_unclipped():
    dist = DesignDistribution(3, std0=2.0, seed=1)
    z, S = dist.sample(1000)
    assert np.abs(z).max() > 1.0                       # unclipped samples leave the range...
    assert S.min() >= 0.4 and S.max() <= 2.5           # ...the simulator never sees that
    lp = dist.log_prob(z).detach().numpy()
    ref = (-0.5 * z ** 2 / 4.0 - np.log(2.0) - 0.5 * np.log(2 * np.pi)).sum(1)
    np.testing.assert_allclose(lp, ref, rtol=1e-10)


def test_defaults_and_coordinates():
    dist = DesignDistribution(15)
    np.testing.assert_allclose(dist.mean_np, 0.0)
    np.testing.assert_allclose(dist.std, 0.577)
    np.testing.assert_allclose(dist.mode(), 1.45)
    np.testing.assert_allclose(dist.to_stiffness([-1, 1, 5]), [0.4, 2.5, 2.5])
    with pytest.raises(ValueError):
        dist.update(np.zeros((4, 15)), np.array([1.0, np.nan, 0, 0]))


def test_state_roundtrip():
    a = DesignDistribution(3, seed=2)
    z, _ = a.sample(8)
    a.update(z, np.arange(8.0))
    b = DesignDistribution(3, seed=99)
    b.load_state_dict(a.state_dict())
    np.testing.assert_allclose(a.mean_np, b.mean_np)
    np.testing.assert_allclose(a.sample(4)[0], b.sample(4)[0])
