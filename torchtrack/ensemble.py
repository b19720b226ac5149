"""Several trackers on one video, their outputs combined joint by joint (beyond the paper).

One tracker's result depends on its random draws: on the synthetic suite a run's mean 2D
error moves by 0.5-1.5 px with the seed alone, and where one run loses a limb for a while the
others mostly do not lose it at the same frames. ``ensemble: K`` (``TrackerConfig.ensemble``)
tracks with ``K`` members, the tracker with seeds ``seed, seed + 1, ...``, each on its own
(they share nothing but the frames), and writes per frame, joint by joint, the members' mean
weighted by their match scores for that joint to the power ``SCORE_POWER`` (8): a member that
has lost a limb mostly matches it worse than those that have not.

* ``joints2d``, ``scores``: that weighted mean;
* ``angles``: the inverse kinematics of the weighted mean of the members' 3D joints (the
  root's rotation taken from member 0; the tracker never turns it);
* ``joints3d``: forward kinematics of those angles with the model's bone lengths from that
  mean pelvis, so that the written pose keeps its bones' lengths and agrees with its angles,
  as a single tracker's does.

How to combine was chosen on the single tracker's own runs combined after the fact (seeds
0-5 of six clips, first 200 frames, three members): the per-coordinate median 8.69 px, the
plain mean 8.61, the score-weighted mean with powers 1, 2, 4, 8, 16: 8.55, 8.50, 8.44, 8.38,
8.35 (two and five members alike); on clips not used to choose, walk (24 seeds) 8.21 / 8.13
/ 8.11 px for the median, the mean and power 8, walk_turn (12 seeds) 9.55 / 9.55 / 9.42.

Measured (``docs/RESULTS.md``, eighteenth session): three members on the suite's first 200
frames (six clips, seeds 0 and 3 against the single tracker's seeds 0-5), mean 2D error 9.47
-> 8.31 px (better on all six clips; wave_plain 3.83 -> 2.75), p95 38.0 -> 33.8 px, lost
frames 7.8% -> 6.2%, PA-MPJPE 97.3 -> 92.0 mm (the per-coordinate median: 8.65 px, p95 34.8,
6.9%, 93.5 mm); 2.63 against 7.83 fps (``bench_track.py``). With the girdle prior
(nineteenth session): 8.02 against 9.26 px, PA-MPJPE 88.8 against 95.1 mm.

Two members are the default (twentieth session): on the CPU they are stepped in two worker
processes at once (``workers``, :mod:`torchtrack.workers`), which on a 2-core machine costs
little of one tracker's speed (``bench_track.py``, quiet: 8.18 against 8.34 fps; in this one
process 4.3) for the two members' mean error: 9.26 -> 8.41 px on the protocol above, combined
after the fact from the single tracker's seeds 0-5 in pairs.

Resuming (``--resume``) restores every member from the combined rows written; they then go
their own ways again with their own draws.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from .skeleton import inverse_kinematics


SCORE_POWER = 8     # each member's weight for a joint: its match score to this power


def combine_weights(scores: np.ndarray) -> np.ndarray:
    """``(K, J)`` members' scores -> ``(K, J)`` weights summing to 1 over the members:
    ``score ** SCORE_POWER`` (a score of 0 counts as 1e-6, so that a joint all members lost
    still gets their mean)."""
    w = np.clip(np.nan_to_num(scores, nan=0.0), 1e-6, 1.0) ** SCORE_POWER
    return w / w.sum(0, keepdims=True)


@dataclass(frozen=True)
class EnsembleModel:
    """The members' :class:`~torchtrack.tracker.TrackModel` (one per seed: each draws its own
    scored pixel subsets), or with the members in worker processes a :class:`RemoteModel`
    each. The fields a run reports are member 0's (the same in all)."""
    members: tuple

    @property
    def bone_lengths(self) -> torch.Tensor:
        return self.members[0].bone_lengths

    @property
    def root_scale(self) -> float:
        return self.members[0].root_scale


@dataclass(frozen=True)
class RemoteModel:
    """What this process knows of a member whose model lives in a worker process."""
    bone_lengths: torch.Tensor
    root_scale: float
    root_rot: torch.Tensor      # (3, 3) the root's rotation (the tracker never turns it)


@dataclass(frozen=True)
class RemoteState:
    """A member's state that lives in a worker process: its frame, and how many commands
    the worker has carried out (a state can be stepped once: the worker's moves on)."""
    frame: int
    version: int


@dataclass(frozen=True)
class EnsembleState:
    """The members' :class:`~torchtrack.tracker.TrackState` (or :class:`RemoteState`) and the
    frame they are at (``replace(state, frame=f)`` sets every member's frame too)."""
    frame: int
    members: tuple

    def __post_init__(self):
        if any(m.frame != self.frame for m in self.members):
            object.__setattr__(self, "members",
                               tuple(replace(m, frame=self.frame) for m in self.members))


class EnsembleTracker(nn.Module):
    """``K`` :class:`~torchtrack.tracker.Tracker` members with seeds ``seed + m``, used like
    one tracker: ``initialise``, ``step``, ``outputs``, ``restore`` and ``restarts`` have the
    tracker's signatures, on :class:`EnsembleModel` / :class:`EnsembleState`.

    With ``workers`` above 1 and tracking on the CPU, the members are stepped in that many
    worker processes side by side (:mod:`torchtrack.workers`; member ``m`` in worker ``m %
    workers``), each member exactly as it runs here. Their models and states then live in
    the workers (the returned ones are :class:`RemoteModel` / :class:`RemoteState`), so a
    state can be stepped only once, forward; :meth:`close` (or the end of the program) ends
    the workers, and ``initialise`` starts them again."""

    def __init__(self, members, workers: int = 1):
        super().__init__()
        if len(members) < 2:
            raise ValueError("an ensemble needs two members or more")
        self.members = nn.ModuleList(members)
        self.config = members[0].config
        self.workers = max(1, min(int(workers), len(members)))
        self._pool = None
        self._remote = None     # (version, member rows in member order, restarts)

    @property
    def processes(self) -> int:
        """The worker processes stepping the members now (1: none, all in this one)."""
        return len(self._pool.procs) if self._pool is not None else 1

    @property
    def restarts(self) -> dict:
        """The members' restart counts, summed (``Tracker.restarts``'s layout)."""
        counts = (self._remote[2] if self._pool is not None
                  else [member.restarts for member in self.members])
        total: dict = {}
        for member in counts:
            for part, count in member.items():
                into = total.setdefault(part, {})
                for key, value in count.items():
                    into[key] = into.get(key, 0) + value
        return total

    def initialise(self, frame_bgr: np.ndarray, ann, focal_px: float, **kwargs
                   ) -> tuple[EnsembleModel, EnsembleState]:
        self.close()
        answers = None
        if self.workers > 1 and torch.device(kwargs.get("device", "cpu")).type == "cpu":
            answers = self._start(frame_bgr, ann, focal_px, kwargs)
        if answers is not None:
            bones, scale, root = answers[0][2]
            self._take(answers, 0)
            model = RemoteModel(bones, scale, root)
            return (EnsembleModel((model,) * len(self.members)),
                    self._remote_state(self._remote[1][0][1]))
        pairs = [m.initialise(frame_bgr, ann, focal_px, **kwargs) for m in self.members]
        states = tuple(s for _, s in pairs)
        return EnsembleModel(tuple(m for m, _ in pairs)), EnsembleState(states[0].frame, states)

    def restore(self, model: EnsembleModel, state: EnsembleState, rows: dict) -> EnsembleState:
        if self._pool is not None:
            self._check(state)
            self._take(self._pool.call("restore", rows), self._remote[0] + 1)
            return self._remote_state(self._remote[1][0][1])
        states = tuple(m.restore(mm, s, rows) for m, mm, s in
                       zip(self.members, model.members, state.members))
        return EnsembleState(states[0].frame, states)

    def step(self, model: EnsembleModel, state: EnsembleState, frame_bgr: np.ndarray
             ) -> EnsembleState:
        if self._pool is not None:
            self._check(state)
            frame = frame_bgr.cpu() if isinstance(frame_bgr, torch.Tensor) else frame_bgr
            self._take(self._pool.call("step", frame, state.frame), self._remote[0] + 1)
            return self._remote_state(self._remote[1][0][1])
        # In this process, one after another: stepping them in two threads was slower here
        # (2.45 against 2.63 fps for three members on this 2-core machine; the tracker's
        # Python holds the GIL).
        states = tuple(m.step(mm, s, frame_bgr) for m, mm, s in
                       zip(self.members, model.members, state.members))
        return EnsembleState(states[0].frame, states)

    @torch.inference_mode()
    def outputs(self, model: EnsembleModel, state: EnsembleState
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One results row combined from the members' rows (module docstring)."""
        if self._pool is not None:
            self._check(state)
            rows = [row for row, _ in self._remote[1]]
            root = model.members[0].root_rot
        else:
            rows = [m.outputs(mm, s) for m, mm, s in
                    zip(self.members, model.members, state.members)]
            root = state.members[0].rot[0]
        joints2d, joints3d, _, scores = (np.stack(x) for x in zip(*rows))   # (K, J, ...)
        weight = combine_weights(scores)                                    # (K, J)
        joints2d = (weight[..., None] * joints2d).sum(0)
        joints3d = (weight[..., None] * joints3d).sum(0)
        scores = (weight * scores).sum(0)
        like = dict(dtype=root.dtype, device=root.device)
        j3 = torch.as_tensor(joints3d, **like)
        angles = inverse_kinematics(j3[None], root[None])[0]
        fk = self.members[0].skeleton(angles[None], model.bone_lengths.to(**like), j3[None, 0],
                                      root[None])
        return (joints2d, fk.joints[0].cpu().double().numpy(),
                torch.rad2deg(angles).cpu().double().numpy(), scores)

    def close(self) -> None:
        """End the worker processes, if any (a no-op in this process)."""
        if self._pool is not None:
            self._pool.close()
        self._pool = self._remote = None

    def __del__(self):
        try:
            self.close()
        except Exception:       # noqa: BLE001 -- at interpreter exit the workers end anyway
            pass

    def _start(self, frame_bgr, ann, focal_px: float, kwargs: dict) -> list | None:
        """Start the workers and initialise the members there; where the workers cannot
        start (no ``sys.executable`` to run, an embedding interpreter), warn and leave the
        members in this process (``None``). A user's error is raised as it is."""
        from .errors import UserError
        from .workers import WorkerPool

        try:
            self._pool = WorkerPool([[m.config for m in self.members[w::self.workers]]
                                     for w in range(self.workers)])
            return self._pool.call("initialise", frame_bgr, ann, focal_px, kwargs)
        except UserError:
            self.close()
            raise
        except (OSError, RuntimeError, ValueError) as e:
            self.close()
            self.workers = 1
            detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            warnings.warn(f"the ensemble's worker processes did not start ({detail}); its "
                          f"members run one after another in this process", RuntimeWarning,
                          stacklevel=3)
            return None

    # The members in worker processes: their answers kept in member order.

    def _take(self, answers: list, version: int) -> None:
        rows = [None] * len(self.members)
        restarts = [None] * len(self.members)
        for w, answer in enumerate(answers):
            for i, (row, restart) in enumerate(zip(answer[0], answer[1])):
                rows[w + i * self.workers] = row
                restarts[w + i * self.workers] = restart
        self._remote = (version, rows, restarts)

    def _remote_state(self, frame: int) -> EnsembleState:
        version = self._remote[0]
        return EnsembleState(frame, tuple(RemoteState(frame, version) for _ in self.members))

    def _check(self, state: EnsembleState) -> None:
        if not state.members or state.members[0].version != self._remote[0]:
            raise ValueError("this ensemble's members run in worker processes, which have "
                             "moved on from that state: step only the latest state")
