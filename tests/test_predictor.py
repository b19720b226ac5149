"""predictor.py: reproducibility, prediction ahead on a constant-velocity track, spreads."""
from __future__ import annotations

import pytest
import torch

from torchtrack.errors import UserError
from torchtrack.predictor import (ParticlePredictor, init_state, sample_candidates,
                                  systematic_resample)


def _track(predictor, uv0, velocity, frames, generator, m=400):
    state = predictor.init_state(uv0, m)
    for t in range(1, frames + 1):
        state, mean, spread = predictor.predict(state, generator)
        state = predictor.update(state, uv0 + t * velocity)
    return state


def test_same_seed_same_candidates(dtype):
    predictor = ParticlePredictor()
    uv = torch.tensor([[100.0, 50.0], [30.0, 40.0]], dtype=dtype)

    def run(seed):
        g = torch.Generator().manual_seed(seed)
        state = predictor.init_state(uv, 64)
        state, mean, spread = predictor(state, g)
        state = predictor.update(state, uv + 1)
        state, mean, spread = predictor(state, g)
        return predictor.candidates(state, mean, spread, 100, g)

    a, b, c = run(1), run(1), run(2)
    assert a.shape == (2, 100, 2) and a.dtype == dtype
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_constant_velocity_is_predicted_ahead(generator):
    predictor = ParticlePredictor()
    uv0 = torch.tensor([[100.0, 200.0], [300.0, 100.0]])
    velocity = torch.tensor([[6.0, -3.0], [0.0, 0.0]])
    state = _track(predictor, uv0, velocity, 15, generator)
    _, mean, spread = predictor.predict(state, generator)
    target = uv0 + 16 * velocity
    last = uv0 + 15 * velocity
    err = (mean - target).norm(dim=-1)
    assert err[0] < 3.5, err            # ahead of the last observation, on the track
    assert (mean[0] - last[0]).norm() > 4.0
    assert err[1] < 1.5                  # a still joint stays put
    assert spread[0] > spread[1]         # noise grows with speed


def test_candidate_spread_follows_sigma(generator):
    center = torch.tensor([[10.0, 20.0], [-5.0, 0.0]])
    spread = torch.tensor([3.0, 7.0])
    cand = sample_candidates(center, spread, 4000, generator, mix=(1, 0, 0))
    std = (cand - center[:, None]).std(dim=1)
    assert torch.allclose(std, spread[:, None].expand(2, 2), rtol=0.08)
    assert torch.allclose(cand.mean(1), center, atol=0.5)


def test_candidate_groups(generator):
    center = torch.tensor([50.0, 60.0])
    last = torch.tensor([80.0, 60.0])
    cand = sample_candidates(center, 2.0, 1000, generator, last=last, ring=(2.0, 4.0))
    assert cand.shape == (1000, 2)
    pred, prev, ring = cand[:500], cand[500:750], cand[750:]
    assert (pred.mean(0) - center).norm() < 0.5 and (prev.mean(0) - last).norm() < 0.7
    r = (ring - center).norm(dim=-1)
    assert r.min() >= 4.0 - 1e-4 and r.max() <= 8.0 + 1e-4


def test_systematic_resample_follows_weights():
    w = torch.tensor([[0.0, 0.5, 0.0, 0.5], [0.25, 0.25, 0.25, 0.25], [1.0, 0.0, 0.0, 0.0]])
    idx = systematic_resample(w)
    assert idx.tolist() == [[1, 1, 3, 3], [0, 1, 2, 3], [0, 0, 0, 0]]


def test_low_score_trusts_observation_less(generator):
    predictor = ParticlePredictor()
    uv = torch.tensor([[0.0, 0.0]])
    state = predictor.init_state(uv, 500)
    state, _, _ = predictor.predict(state, generator)
    state, _, _ = predictor.predict(state, generator)
    obs = torch.tensor([[4.0, 0.0]])
    strong = predictor.update(state, obs, torch.tensor([1.0]))
    weak = predictor.update(state, obs, torch.tensor([0.1]))
    mean = lambda s: (s.weights[..., None] * s.particles[..., :2]).sum(1)  # noqa: E731
    assert mean(strong)[0, 0] > mean(weak)[0, 0]
    torch.testing.assert_close(strong.weights.sum(-1), torch.ones(1))


def test_errors():
    with pytest.raises(UserError):
        init_state(torch.zeros(3, 2), 0)
    with pytest.raises(UserError):
        ParticlePredictor(damping=1.5)
    with pytest.raises(UserError):
        sample_candidates(torch.zeros(2), 1.0, 0, torch.Generator())
    with pytest.raises(UserError):
        init_state(torch.zeros(3, 3), 5)
