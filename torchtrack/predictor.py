"""Where each joint will be next: a particle filter on its image track, and the candidates.

Model (per joint, image pixels, one step per frame):

* State of a particle: position ``(u, v)`` and velocity ``(du, dv)`` in pixels per frame.
* Motion: constant velocity with damping, ``vel' = damping * vel + e_v``,
  ``pos' = pos + vel' + e_p``, with noise that grows with speed (fast limbs are less
  predictable): ``sigma_v = sigma_vel + speed_gain * |vel|``, ``e_p ~ N(0, sigma_pos^2)``.
* Observation: the tracker's chosen position of the joint. Particles are reweighted by a
  Gaussian likelihood of width ``sigma_obs / score`` (a poor match is trusted less) and
  resampled (systematic, deterministic offset) when the effective sample size drops below half.

Candidates (:func:`sample_candidates`) mix three groups, so that both fast motion and sudden
stops are covered: Gaussian around the prediction, Gaussian around the last observed position,
and a wider ring (radius uniform in ``[ring[0], ring[1]] * spread``) around the prediction.

State is the explicit frozen :class:`PredictorState`; all randomness comes from a
``torch.Generator`` passed in, which must live on the state's device.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .errors import UserError, check_tensor


@dataclass(frozen=True)
class PredictorState:
    """Particle filter state of every joint (J joints, M particles).

    Fields:
        particles: ``(J, M, 4)`` ``(u, v, du, dv)``, pixels and pixels per frame.
        weights: ``(J, M)`` normalised weights (rows sum to 1).
        last_uv: ``(J, 2)`` last observed position of each joint.
    """
    particles: torch.Tensor
    weights: torch.Tensor
    last_uv: torch.Tensor


def init_state(uv: torch.Tensor, num_particles: int) -> PredictorState:
    """All particles at the annotated position, at rest, equally weighted.

    Args:
        uv: ``(J, 2)`` joint positions, pixels (float).
        num_particles: ``M``.
    """
    check_tensor(uv, "uv", ["J", 2])
    if num_particles < 1:
        raise UserError(f"the number of particles must be at least 1, got {num_particles}")
    j = uv.shape[0]
    particles = torch.cat([uv[:, None, :].expand(j, num_particles, 2),
                           uv.new_zeros(j, num_particles, 2)], -1)
    weights = uv.new_full((j, num_particles), 1.0 / num_particles)
    return PredictorState(particles.contiguous(), weights, uv.clone())


def predict_particles(state: PredictorState, generator: torch.Generator, *,
                      damping: float = 0.9, sigma_pos: float = 1.0, sigma_vel: float = 1.5,
                      speed_gain: float = 0.25
                      ) -> tuple[PredictorState, torch.Tensor, torch.Tensor]:
    """One motion step of every particle.

    Returns:
        the predicted state, ``mean (J, 2)`` (weighted mean position) and ``spread (J,)``
        (RMS distance of the particles from it, per axis, in pixels; never below ``sigma_pos``).
    """
    pos, vel = state.particles[..., :2], state.particles[..., 2:]
    speed = vel.norm(dim=-1, keepdim=True)                              # (J, M, 1)
    noise = torch.randn(state.particles.shape, generator=generator,
                        dtype=pos.dtype, device=pos.device)           # (J, M, 4)
    vel = damping * vel + (sigma_vel + speed_gain * speed) * noise[..., 2:]
    pos = pos + vel + sigma_pos * noise[..., :2]
    particles = torch.cat([pos, vel], -1)
    w = state.weights[..., None]
    mean = (w * pos).sum(1)                                             # (J, 2)
    var = (w * (pos - mean[:, None]) ** 2).sum(1).mean(-1)              # (J,)
    spread = var.sqrt().clamp_min(sigma_pos)
    return PredictorState(particles, state.weights, state.last_uv), mean, spread


def systematic_resample(weights: torch.Tensor) -> torch.Tensor:
    """Indices ``(J, M)`` drawn by systematic resampling with the fixed offset 1/2.

    Args:
        weights: ``(J, M)`` normalised weights.
    """
    j, m = weights.shape
    cdf = weights.cumsum(-1)
    cdf = cdf / cdf[:, -1:].clamp_min(torch.finfo(cdf.dtype).tiny)
    marks = (torch.arange(m, dtype=weights.dtype, device=weights.device) + 0.5) / m
    idx = torch.searchsorted(cdf, marks.expand(j, m).contiguous())
    return idx.clamp_max(m - 1)


def update_particles(state: PredictorState, observed_uv: torch.Tensor,
                     scores: torch.Tensor | None = None, *, sigma_obs: float = 3.0,
                     min_score: float = 0.05) -> PredictorState:
    """Reweight by the observation, resample where the weights have degenerated.

    Args:
        observed_uv: ``(J, 2)`` the tracker's positions this frame.
        scores: ``(J,)`` match scores in ``[0, 1]``; the likelihood width is
            ``sigma_obs / max(score, min_score)``. None: all 1.
    """
    check_tensor(observed_uv, "observed_uv", [state.particles.shape[0], 2])
    pos = state.particles[..., :2]
    sigma = observed_uv.new_full((observed_uv.shape[0],), sigma_obs)
    if scores is not None:
        check_tensor(scores, "scores", [observed_uv.shape[0]])
        sigma = sigma / scores.clamp(min_score, 1)
    d2 = ((pos - observed_uv[:, None]) ** 2).sum(-1)                    # (J, M)
    prior = state.weights.clamp_min(torch.finfo(pos.dtype).tiny).log()
    logw = prior - d2 / (2 * sigma[:, None] ** 2)
    weights = torch.softmax(logw, -1)
    ess = 1.0 / (weights ** 2).sum(-1)                                  # (J,)
    m = weights.shape[1]
    idx = systematic_resample(weights)                                  # (J, M)
    resampled = torch.gather(state.particles, 1, idx[..., None].expand(-1, -1, 4))
    degenerate = (ess < m / 2)[:, None]
    particles = torch.where(degenerate[..., None], resampled, state.particles)
    weights = torch.where(degenerate, weights.new_full((), 1.0 / m), weights)
    return PredictorState(particles, weights, observed_uv.clone())


def sample_candidates(center: torch.Tensor, spread: torch.Tensor | float, n: int,
                      generator: torch.Generator, *, last: torch.Tensor | None = None,
                      mix: tuple[float, float, float] = (0.5, 0.25, 0.25),
                      ring: tuple[float, float] = (2.0, 4.0)) -> torch.Tensor:
    """Draw candidate image positions around a prediction.

    Args:
        center: ``(J, 2)`` or ``(2,)`` predicted positions.
        spread: ``(J,)``, ``()`` or a number: the Gaussian sigma per axis, pixels.
        n: ``N`` candidates per joint.
        generator: on ``center``'s device.
        last: positions of the same shape as ``center`` for the second group (default
            ``center``).
        mix: shares of the three groups (prediction, last position, ring); normalised.
        ring: inner and outer ring radius in units of ``spread``.

    Returns:
        ``(J, N, 2)`` or ``(N, 2)``: the groups in order (counts ``round(n * share)``, the ring
        taking the remainder).
    """
    check_tensor(center, "center", ["*", 2])
    if n < 1:
        raise UserError(f"the number of candidates must be at least 1, got {n}")
    if min(mix) < 0 or sum(mix) <= 0:
        raise UserError(f"candidate mix shares must be non-negative and not all 0, got {mix}")
    single = center.dim() == 1
    c = center.reshape(-1, 2)
    prev = c if last is None else last.reshape(-1, 2)
    j = c.shape[0]
    sigma = torch.as_tensor(spread, dtype=c.dtype, device=c.device).reshape(-1)
    sigma = sigma.expand(j)[:, None, None]                              # (J, 1, 1)
    total = float(sum(mix))
    n_pred = round(n * mix[0] / total)
    n_last = min(round(n * mix[1] / total), n - n_pred)
    n_ring = n - n_pred - n_last
    kw = dict(generator=generator, dtype=c.dtype, device=c.device)
    gauss = torch.randn(j, n_pred + n_last, 2, **kw)
    anchor = torch.cat([c[:, None].expand(j, n_pred, 2), prev[:, None].expand(j, n_last, 2)], 1)
    near = anchor + sigma * gauss
    radius = ring[0] + (ring[1] - ring[0]) * torch.rand(j, n_ring, **kw)
    angle = 2 * math.pi * torch.rand(j, n_ring, **kw)
    wide = c[:, None] + sigma * (radius[..., None]
                                 * torch.stack([torch.cos(angle), torch.sin(angle)], -1))
    out = torch.cat([near, wide], 1)                                    # (J, N, 2)
    return out[0] if single else out


class ParticlePredictor(nn.Module):
    """The particle filter's settings; every method is a pure step on a :class:`PredictorState`.

    ``forward(state, generator) -> (state, mean (J, 2), spread (J,))`` is :meth:`predict`.

    Args:
        damping: velocity kept per frame (0: no motion model, 1: constant velocity).
        sigma_pos, sigma_vel: process noise on position and velocity, pixels (per frame).
        speed_gain: extra velocity noise per pixel/frame of speed.
        sigma_obs: observation likelihood width, pixels.
        mix, ring: candidate groups (see :func:`sample_candidates`).
    """

    def __init__(self, damping: float = 0.9, sigma_pos: float = 1.0, sigma_vel: float = 1.5,
                 speed_gain: float = 0.25, sigma_obs: float = 3.0,
                 mix: tuple[float, float, float] = (0.5, 0.25, 0.25),
                 ring: tuple[float, float] = (2.0, 4.0)):
        super().__init__()
        if not 0 <= damping <= 1:
            raise UserError(f"predictor damping must be in [0, 1], got {damping}")
        if min(sigma_pos, sigma_vel, sigma_obs) <= 0 or speed_gain < 0:
            raise UserError("predictor noise sigmas must be positive and speed_gain >= 0")
        self.damping, self.sigma_pos, self.sigma_vel = damping, sigma_pos, sigma_vel
        self.speed_gain, self.sigma_obs = speed_gain, sigma_obs
        self.mix, self.ring = tuple(mix), tuple(ring)

    def init_state(self, uv: torch.Tensor, num_particles: int = 256) -> PredictorState:
        """See :func:`init_state`."""
        return init_state(uv, num_particles)

    def predict(self, state: PredictorState, generator: torch.Generator
                ) -> tuple[PredictorState, torch.Tensor, torch.Tensor]:
        """See :func:`predict_particles`."""
        return predict_particles(state, generator, damping=self.damping,
                                 sigma_pos=self.sigma_pos, sigma_vel=self.sigma_vel,
                                 speed_gain=self.speed_gain)

    def update(self, state: PredictorState, observed_uv: torch.Tensor,
               scores: torch.Tensor | None = None) -> PredictorState:
        """See :func:`update_particles`."""
        return update_particles(state, observed_uv, scores, sigma_obs=self.sigma_obs)

    def sample_candidates(self, center: torch.Tensor, spread: torch.Tensor | float, n: int,
                          generator: torch.Generator,
                          last: torch.Tensor | None = None) -> torch.Tensor:
        """See :func:`sample_candidates` (with this predictor's mix and ring)."""
        return sample_candidates(center, spread, n, generator, last=last, mix=self.mix,
                                 ring=self.ring)

    def candidates(self, state: PredictorState, mean: torch.Tensor, spread: torch.Tensor,
                   n: int, generator: torch.Generator) -> torch.Tensor:
        """``(J, N, 2)`` candidates around ``mean``, the second group around ``state.last_uv``."""
        return self.sample_candidates(mean, spread, n, generator, last=state.last_uv)

    def forward(self, state: PredictorState, generator: torch.Generator
                ) -> tuple[PredictorState, torch.Tensor, torch.Tensor]:
        return self.predict(state, generator)
