"""The Tracker: the five parts composed into per-frame 3D pose recovery (paper section 4).

Per frame, parents before children:

1. The frame is quantised to colour bins once; a static-camera background model gives each
   pixel a foreground probability (used to weight pixels, never as a score on its own).
2. The root (pelvis) is found by local search over image translation and scale, scored by its
   own rectangle together with the torso's rectangle carried rigidly at its last pose; then
   its depth once more, with the shoulders, hips, neck and head carried along
   (``depth_candidates``, see ``Tracker._root_depth``), predicted nearer where the recent
   frames' shins and head ran on past their ends (``depth_reach``, ``Tracker._reach``).
3. Every other joint draws candidates around its predicted position, in polar form about its
   already placed parent (direction and foreshortening of the bone); each 2D candidate gets
   both depth roots of eq. 3, IK gives its Euler angles, FK its deformed template, and all of
   them are scored as one batch; a fine pass follows around the best (with ``coarse_pixels``
   the coarse passes score a fixed subset of the scored pixels, and only the fine pass's
   scores decide). The torso (spine, neck, head) is placed segment by segment; the limb
   chains (shoulder -> elbow -> wrist, hip -> knee -> ankle) by beam search, the path that
   scores best together, the right and the left chain of a pair in the same batches (each as
   if the other were not placed yet).
4. The chosen segment's template is splatted into a depth map of placed segments: later
   segments may not claim those pixels unless they lie clearly in front of them (this is both
   self-occlusion and "a pixel explained once is not explained again"). Left and right limbs
   that claim the same pixels are resolved by trying both orders.

Beyond the paper (weighted or switched in :class:`~torchtrack.config.TrackerConfig`): a
per-pixel colour-layout term next to the histogram, an edge term (``w_edge``: pairs of points
across each rectangle's long sides, the inner one of the part's colours, the outer one not; a
template too small for its part lies inside its colour and loses it), foreground weighting,
bounded motion / foreshortening (the torso's stiffer than the limbs', ``w_length_torso``; the
ankles' own, ``w_length_ankles``) /
depth-velocity / torso-stiffness priors, the legs' joint limits (``w_limits``: of a knee's or
an ankle's two depth roots, the one a body can take), beam search over limb chains, the root's
scale searched per frame and its search widened while it matches poorly, both depth roots kept,
a fixed low score for the share of a template that cannot be seen (``hidden_score``: a limb
behind the body is not forced out), a reward for the foreground a limb covers where no placed
segment lies (``w_explain``: a forearm folded onto its upper arm or lying on the chest matches
its colours as well as the true one, but explains less of the body), arms of other colours
than the chest seeing through the torso's rectangles where a pixel shows the arm's colours and
none of the torso's (``see_through``: a bare forearm held across the shirt; the depth map alone
hid it behind the chest, see :func:`_splat_into`), and self-recovery of lost
limbs (``leg_restart``, ``arm_restart``: where a pair leaves the foreground it can reach
unexplained, it is placed again from the annotated pose, see ``Tracker._restart``), and the
body's turn about its vertical axis (``turn_candidates``: shoulders and hips turned together
before the limbs are searched, see ``Tracker._turn``), a gait prior while the body walks
(``w_gait``, off by default: the two legs, and the two arms, swing against each other, see
:func:`_gait_penalty`), a girdle prior (``w_girdle``: both hips keep the line through the
pelvis they were annotated with, one rigid bone); the written 3D pose reads each bone's
foreshortening ``foreshortening_bias`` nearer 1 (:func:`_unleaned`).

Conventions: see :mod:`torchtrack.skeleton` (axes, Euler order) and :mod:`torchtrack.camera`.
Everything per frame lives in :class:`TrackState`; what is fixed for a video lives in
:class:`TrackModel`. The module itself holds only its parts and its settings.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch
from torch import nn

from .annotation import Annotation
from .camera import calibrate_k, focal_from_fov, solve_child_depth
from .cardboard import (ROOT, CardboardRenderer, FrameMaps, Template, TemplateGroup,
                        _deform, build_cardboard, prepare_frame, score_poses)
from .config import TrackerConfig
from .errors import UserError
from .histogram import HistogramBhattacharyya
from .skeleton import (JOINT_INDEX, JOINTS, LEVEL_ORDER, LEVEL_SIZES, PARENTS, REST_AXIS,
                       REST_SIGN, S, SkeletonFK, bone_lengths_from_annotation,
                       inverse_kinematics, segment_ik)

J = len(JOINTS)
_IDX = JOINT_INDEX

# Placement order: large, reliable parts first; limbs as parent -> child chains.
TORSO_ORDER = ("spine", "neck", "head")
CHAINS = (("r_shoulder", "r_elbow", "r_wrist"), ("l_shoulder", "l_elbow", "l_wrist"),
          ("r_hip", "r_knee", "r_ankle"), ("l_hip", "l_knee", "l_ankle"))
# Angular search spread (radians) of each segment's bone direction between frames.
_SIGMA_THETA = {"spine": 0.06, "neck": 0.05, "head": 0.08, "r_shoulder": 0.05,
                "l_shoulder": 0.05, "r_hip": 0.10, "l_hip": 0.10}
_SIGMA_THETA_LIMB = 0.22
# Torso parts whose Euler angles are held near their last value (stiffness prior).
_STIFF = {"neck", "r_shoulder", "l_shoulder"}
_ARMS = tuple(tuple(_IDX[n] for n in chain) for chain in CHAINS[:2])
_LEGS = tuple(tuple(_IDX[n] for n in chain) for chain in CHAINS[2:])
_EXPLAIN_WEIGHT = 2.0   # restarts: worth of explaining all the foreground a pair can reach,
#                         against the pair's six joints' summed match
# Each pair of limbs that can restart: its chains, the joint its rest pose hangs from, and how
# widely the re-placement searches about that rest pose (as if the limbs had matched poorly
# for that many frames): legs lost are mostly folded up and hang near the rest pose again,
# arms lost are often raised or swinging, well away from it.
_RESTART = {"legs": (_LEGS, 0, 0), "arms": (_ARMS, _IDX["neck"], 3)}
_OCCLUSION_M = 0.08     # a pixel counts as in front of a placed segment only this much nearer
_ROOT_PRIOR = 2.25      # the root's motion prior's width, in search radii: at 1.5 it lost jumps
#                         at take-off, where the pelvis turns from sinking to rising in a frame
_ROOT_LOST = 0.25       # how far the root's recovery share spreads per poorly matched frame
_REACH_JOINTS = (_IDX["r_ankle"], _IDX["l_ankle"], _IDX["head"])   # see Tracker._reach
_REACH_STRETCH = 1.25   # the rectangles' length probed past their ends
_REACH_FROM = -0.05     # the least of their reaches from which the root's depth is nudged
_REACH_FULL = -0.02     # nearer, and from which by all of depth_reach
_REACH_KEEP = 0.8       # the share of the reach's moving average kept per frame: a lag lasts,
#                         a shin on a background of its colour passes
_DEPTH_KEEP = 0.5       # the share of the root's last change of depth predicted for this frame
_DEPTH_JOINTS = tuple(_IDX[n] for n in ("spine", "neck", "head", "r_shoulder", "l_shoulder",
                                        "r_hip", "l_hip"))   # rectangles that score the depth
_HIP_EXTENSION = 0.4    # a thigh's largest backward component (of a unit vector): about 24 deg
_LIMIT_SOFT = 0.15      # how far past a joint limit its penalty reaches 0.39 of w_limits
_TURN_PAIRS = ((_IDX["r_shoulder"], _IDX["l_shoulder"]), (_IDX["r_hip"], _IDX["l_hip"]))
_BELOW = {chain[0]: chain[1:] for chain in _ARMS + _LEGS}   # the joints below a shoulder / hip
# The segments from a shoulder (hip) down to each elbow and wrist (knee and ankle).
_LIMB_SEGS = {j: [i - 1 for i in chain[1:k + 1]] for chain in _ARMS + _LEGS
              for k, j in enumerate(chain) if k > 0}
_OTHER = {_ARMS[0]: _ARMS[1], _ARMS[1]: _ARMS[0], _LEGS[0]: _LEGS[1], _LEGS[1]: _LEGS[0]}
_TURN_SIGMA = 0.06      # the spread of the body's turn between frames about its last turn (rad)
_TURN_KEEP = 0.8        # the share of this frame's turn predicted for the next
_TURN_WIDE = 0.6        # the body's largest turn per frame searched (radians, about 34 deg)
_FACING_SLOW = 0.05     # the pelvis's sustained speed (spine lengths per frame) below which
_FACING_FAST = 0.09     # the facing prior is off, and from which it is whole (walking: 0.12)
_WALK_KEEP = 0.95       # the share of the pelvis's sustained motion kept from frame to frame
_GAIT_FULL = 0.02       # a limb's lead times its pair's (in limb lengths) of a whole gait penalty
_PARTNER = {a: b for pair in _TURN_PAIRS for a, b in (pair, pair[::-1])}   # the other side
_GIRDLE_SIGMA = 0.25    # the girdle prior's width (radians off one line through the parent)
_TORSO_CARDS = (_IDX["spine"], _IDX["neck"])   # the abdomen's and the chest's rectangles
_SEE_THROUGH = tuple(_IDX[n] for n in ("r_elbow", "r_wrist", "l_elbow", "l_wrist"))
_SPLAT_ENDS = 0.15      # template ends left unclaimed (they overlap the neighbours)
_BG_EVERY = 3           # frames between background-model updates


@dataclass(frozen=True)
class TrackModel:
    """What is fixed for one video once the first frame is annotated.

    Fields:
        bone_lengths: ``(S,)`` metres.
        root_scale: the pelvis's scale in the annotated frame, metres per pixel (``s = z / f``).
        focal_px: ``f``; principal_px: ``(cx, cy)`` (Python floats).
        renderer: the :class:`CardboardRenderer` holding the first frame's rectangles.
        subsets: ``(S + 1, P_eval)`` long, the fixed template pixels scored per candidate.
        splat_radius: ``(S + 1,)`` ints, disk radius that closes the gaps between stored pixels.
        image_size: ``(W, H)``.
        init_uv: ``(J, 2)`` annotated joints; init_angles: ``(S, 3)`` their Euler angles.
        templates: ``S + 1`` :class:`Template` restricted to ``subsets`` (what every candidate
            is scored on), built once here rather than ~30 times a frame.
        coarse: ``S + 1`` :class:`Template` on a fixed random ``coarse_pixels`` of ``subsets``
            (the coarse passes'), or None (``coarse_pixels`` 0 or at least ``eval_pixels``:
            they score ``templates``).
        splat_local: ``S`` tensors ``(P_splat, 3)``, each segment's template pixels that a
            placed segment writes into the depth map (its ends left out).
        groups: :class:`_Group` of each tuple of joints placed together, made when first used.
        narrow: how wide the abdomen's and the chest's rectangles in ``templates`` are, over
            their annotated width (below 1 in a frame's copy where the body has turned, see
            ``torso_depth``).
        see_through: the arm joints (elbows, wrists) whose segment's colours differ from the
            chest's (``see_through``): they see through the torso's rectangles where a pixel
            shows their colours and not the torso's (:attr:`FrameMaps.see_through`).
    """
    bone_lengths: torch.Tensor
    root_scale: float
    focal_px: float
    principal_px: tuple[float, float]
    renderer: CardboardRenderer
    subsets: torch.Tensor
    splat_radius: tuple[int, ...]
    image_size: tuple[int, int]
    init_uv: torch.Tensor
    init_angles: torch.Tensor
    templates: tuple[Template, ...]
    splat_local: tuple[torch.Tensor, ...]
    coarse: tuple[Template, ...] | None = None
    groups: dict = field(default_factory=dict, compare=False, repr=False)
    narrow: float = 1.0
    see_through: frozenset = frozenset()


@dataclass(frozen=True)
class _Group:
    """What candidates of ``G`` joints placed together need (:func:`_group`)."""
    joints: torch.Tensor        # (G,) long
    parents: torch.Tensor       # (G,) long
    segments: torch.Tensor      # (G,) long
    axis: int                   # the rest axis, shared
    sign: torch.Tensor          # (G, 1, 1, 1) rest signs
    templates: TemplateGroup
    coarse: TemplateGroup       # the coarse passes' (``templates`` without coarse_pixels)


def _group(model: TrackModel, joints: tuple[int, ...]) -> _Group:
    """The :class:`_Group` of ``joints`` (one joint, or a left / right pair), cached."""
    grp = model.groups.get(joints)
    if grp is None:
        segs = [j - 1 for j in joints]
        if len({REST_AXIS[s] for s in segs}) != 1:
            raise ValueError(f"joints {joints} have different rest axes")
        dev = model.bone_lengths.device
        as_long = lambda xs: torch.tensor(xs, dtype=torch.long, device=dev)  # noqa: E731
        grp = _Group(as_long(joints), as_long([PARENTS[j] for j in joints]), as_long(segs),
                     REST_AXIS[segs[0]],
                     torch.tensor([REST_SIGN[s] for s in segs], dtype=model.bone_lengths.dtype,
                                  device=dev).view(-1, 1, 1, 1),
                     TemplateGroup(tuple(model.templates[s] for s in segs)),
                     TemplateGroup(tuple((model.coarse or model.templates)[s] for s in segs)))
        model.groups[joints] = grp
    return grp


def _rects(model: TrackModel, key: str, rects) -> TemplateGroup:
    """The :class:`TemplateGroup` of rectangles ``rects`` (indices into ``model.templates``)
    that one search scores together, cached in ``model.groups`` under ``key``."""
    group = model.groups.get(key)
    if group is None:
        group = model.groups[key] = TemplateGroup(tuple(model.templates[r] for r in rects))
    return group


@dataclass(frozen=True)
class TrackState:
    """What the tracker carries from one frame to the next.

    Fields:
        frame: the frame this state describes.
        uv: ``(J, 2)`` joints, pixels.
        cam: ``(J, 3)`` joints, camera metres.
        rot: ``(J, 3, 3)`` each segment frame's global rotation (index 0: the root's).
        angles: ``(S, 3)`` Euler angles ``(z, y, x)``, radians, relative to the parent.
        vel: ``(J, 2)`` image velocity, pixels per frame.
        dz_vel: ``(J,)`` change per frame of each joint's depth relative to its parent, metres
            (index 0: the root's own depth).
        scores: ``(J,)`` match scores in ``[0, 1]``.
        weak: ``(J,)`` consecutive frames each joint matched poorly (widens its search).
        background: ``(H, W, 3)`` float background estimate, or None.
        bg_known: ``(H, W)`` bool, where the background has been seen.
        generator: the random source of the candidate sampling.
        turn: ``()`` the body's predicted turn about its vertical axis this frame, radians
            (``_TURN_KEEP`` of the last frame's, :meth:`Tracker._turn`), or None (none yet).
        walk: ``(2,)`` the pelvis's sustained motion in the camera's xz plane, metres per
            frame: a moving average (``_WALK_KEEP``) of its moves, depth counted half (the
            scale search makes it noisy); what the facing prior (``w_facing``) reads.
        reach: ``()`` how much better the shins' and the head's rectangles matched run on
            past their ends than as placed, the least of the three (:meth:`Tracker._reach`),
            a moving average (``_REACH_KEEP``) over the frames; None where not measured
            (``depth_reach`` off, the first frame, a state just restored).
    """
    frame: int
    uv: torch.Tensor
    cam: torch.Tensor
    rot: torch.Tensor
    angles: torch.Tensor
    vel: torch.Tensor
    dz_vel: torch.Tensor
    scores: torch.Tensor
    weak: torch.Tensor
    background: torch.Tensor | None
    bg_known: torch.Tensor | None
    generator: torch.Generator
    turn: torch.Tensor | None = None
    walk: torch.Tensor | None = None
    reach: torch.Tensor | None = None


@dataclass(frozen=True)
class _Placed:
    """The candidates of one segment, scored (``M`` candidates)."""
    uv: torch.Tensor        # (M, 2)
    cam: torch.Tensor       # (M, 3)
    rot: torch.Tensor       # (M, 3, 3) global
    angles: torch.Tensor    # (M, 3)
    total: torch.Tensor     # (M,) score used for ranking
    match: torch.Tensor     # (M,) appearance match in [0, 1]
    theta: torch.Tensor     # (M,) bone direction on the image, radians
    ratio: torch.Tensor     # (M,) image length over the bone's unforeshortened length

    def pick(self, index: torch.Tensor) -> "_Placed":
        return _Placed(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def cat(a: "_Placed", b: "_Placed") -> "_Placed":
        return _Placed(*(torch.cat([getattr(a, f.name), getattr(b, f.name)])
                         for f in fields(a)))


def focal_from_annotation(ann: Annotation, image_size: tuple[int, int], config: TrackerConfig,
                          focal_px: float | None = None) -> tuple[float, str]:
    """The focal length in pixels and how it was found.

    In order: ``focal_px`` (the command line), INIT.json's ``focal_px``, its ``calibration``
    frame (eq. 2 with the annotated bone lengths), or a default field of view.
    """
    if focal_px is not None:
        if not (math.isfinite(focal_px) and focal_px > 0):
            raise UserError(f"--focal-px must be a positive number of pixels, got {focal_px}")
        return float(focal_px), "given on the command line (--focal-px)"
    if ann.focal_px is not None:
        return float(ann.focal_px), "given in INIT.json (focal_px)"
    if ann.calibration is not None:
        lengths, _ = bone_lengths_from_annotation(ann.joints_uv, ann.height_m)
        c = np.asarray(ann.principal_px, dtype=np.float64)
        a, b, cc, d = (torch.as_tensor(p - c) for p in np.asarray(ann.calibration["joints"]))
        seg = {n: lengths[_IDX[n] - 1] for n in ("r_shoulder", "r_elbow", "r_wrist")}
        k = calibrate_k(a, b, cc, d, seg["r_shoulder"], seg["r_elbow"], seg["r_wrist"])
        return 1.0 / float(k), f"calibrated on frame {ann.calibration['frame']} (eq. 2)"
    width = image_size[0]
    return focal_from_fov(config.fov_deg, width), (
        f"assumed {config.fov_deg:g} degree horizontal field of view (give focal_px or a "
        f"calibration frame in INIT.json for metric depth)")


def _polar(parent_uv: torch.Tensor, theta: torch.Tensor, length_px: torch.Tensor) -> torch.Tensor:
    """Points at ``length_px`` from ``parent_uv`` in direction ``theta``: ``(*, 2)``."""
    return parent_uv + torch.stack([torch.cos(theta), torch.sin(theta)], -1) * length_px[..., None]


def _frame_tensor(frame_bgr, device: torch.device) -> torch.Tensor:
    """A frame as an ``(H, W, 3)`` uint8 tensor on ``device``, from numpy or a tensor."""
    if isinstance(frame_bgr, torch.Tensor):
        return frame_bgr.to(device=device)
    return torch.from_numpy(np.ascontiguousarray(frame_bgr)).to(device)


def _clamp_ratio(ratio: torch.Tensor) -> torch.Tensor:
    """Clamp foreshortening ratios into ``[0.05, 1]``. Samples past 1 land on 1 (the bone
    parallel to the image), which makes it the likeliest single value: measured on the
    synthetic clips, that prior is worth about 1 px of mean error over reflecting at 1."""
    return ratio.clamp(0.05, 1.0)


def _unleaned(joints: torch.Tensor, lengths: torch.Tensor, bias: float) -> torch.Tensor:
    """The output's 3D pose: joints ``(J, 3)`` (camera space) with each bone's foreshortening
    read ``bias`` nearer 1, parents first. A bone leaning ``dz / L`` out of the image plane
    shows ``r = sqrt(1 - (dz / L)^2)`` of its length ``L`` (``lengths (S,)``); it becomes
    ``sign(dz) L sqrt(1 - min(1, r + bias)^2)``, its image direction and its length kept.

    A bone lying in the image plane shows its whole length only if both its ends are found
    exactly; the pixels by which they are off make it look shorter, never longer (a candidate
    past the bone's length is put back at it), and near ``r = 1`` a small shortening reads as a
    large lean (``r = 0.97`` leans a quarter of the bone out of the plane). The tracked bones
    leaned in depth where the truth's lay in the image plane: with ``bias`` 0.05 PA-MPJPE fell
    from 104.0 to 97.9 mm over the suite's clips (wave_plain 52.3 to 38.2 mm; first 200 frames,
    seeds 0-5, ``docs/RESULTS.md``, the thirteenth session). Only what is written is changed:
    the tracking itself keeps eq. 3's roots (read nearer 1 there too, the 2D error rose by 1-3
    px on walk and dance). A ``--resume`` rebuilds its state from these written joints."""
    parents = list(PARENTS[1:])
    bone = joints[1:] - joints[parents]                                   # (S, 3)
    ratio = torch.sqrt((1 - (bone[:, 2] / lengths) ** 2).clamp(0, 1))
    dz = torch.sign(bone[:, 2]) * lengths * torch.sqrt((1 - (ratio + bias).clamp(max=1) ** 2)
                                                       .clamp_min(0))
    xy = torch.linalg.vector_norm(bone[:, :2], dim=-1)
    grow = torch.where(xy > 1e-9, torch.sqrt((lengths ** 2 - dz ** 2).clamp_min(0))
                       / xy.clamp_min(1e-9), torch.ones_like(xy))
    bone = torch.cat([bone[:, :2] * grow[:, None], dz[:, None]], -1)
    out = joints.clone()
    start = 0
    for size in LEVEL_SIZES:                      # parents first, a tree level at a time
        idx = list(LEVEL_ORDER[start:start + size])
        start += size
        out[idx] = out[[PARENTS[j] for j in idx]] + bone[[j - 1 for j in idx]]
    return out


def _body_forward(hip: torch.Tensor, side: torch.Tensor, pelvis: torch.Tensor,
                  spine: torch.Tensor) -> torch.Tensor:
    """The way the body faces (unit, camera frame) as one hip hypothesis sees it: the cross
    product of the pelvis-to-left-hip direction (``side`` +1 for the left hip, -1 for the right)
    and the pelvis-to-spine one; ``-z``, towards the camera, in the annotated rest pose.
    ``hip`` ``(G, B, 3)``, ``side`` ``(G,)``, ``pelvis`` and ``spine`` ``(3,)``."""
    lateral = side[:, None, None] * (hip - pelvis)
    forward = torch.linalg.cross(lateral, (spine - pelvis).expand_as(lateral))
    return forward / torch.linalg.vector_norm(forward, dim=-1, keepdim=True).clamp_min(1e-9)


def _leg_limit(unit: torch.Tensor, forward: torch.Tensor,
               thigh: torch.Tensor | None) -> torch.Tensor:
    """The joint-limit penalty in ``[0, 1)`` of leg bones ``unit`` ``(G, B, 2, n, 3)`` (unit
    vectors), given the body's ``forward`` and, for a shank, the ``thigh``'s direction, both
    ``(G, B, 3)``. A thigh may swing forward freely but backward only so far (hip extension:
    its forward component at least ``-_HIP_EXTENSION``); a knee bends one way only, the shank
    towards the back of the thigh. The two depth roots of a leg bone look alike in the image,
    and these limits, which every frame of the synthetic suite's motion capture keeps, tell
    them apart where the legs leave the image plane."""
    if thigh is None:
        x = (unit * forward[:, :, None, None]).sum(-1)
        over = (-_HIP_EXTENSION - x).clamp_min(0)
    else:
        back = (forward * thigh).sum(-1, keepdim=True) * thigh - forward
        back = back / torch.linalg.vector_norm(back, dim=-1, keepdim=True).clamp_min(1e-9)
        over = (-(unit * back[:, :, None, None]).sum(-1)).clamp_min(0)
    return _bounded((over / _LIMIT_SOFT) ** 2)


def _leg_context(hip: torch.Tensor, parent: torch.Tensor, depth: int, side: torch.Tensor,
                 pelvis: torch.Tensor, spine: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """:func:`_leg_limit`'s ``(forward, thigh)`` for the knees (``depth`` 1, ``parent`` the
    hips) or the ankles (``depth`` 2, ``parent`` the knees), each ``(G, B, 3)``."""
    forward = _body_forward(hip, side, pelvis, spine)
    if depth == 1:
        return forward, None
    thigh = parent - hip
    return forward, thigh / torch.linalg.vector_norm(thigh, dim=-1, keepdim=True).clamp_min(1e-9)


def _bounded(x2: torch.Tensor) -> torch.Tensor:
    """A prior's penalty from a squared normalised distance: 0 at 0, tending to 1, so that a
    prior steers between good matches but never forbids a far one (self-recovery)."""
    return 1.0 - torch.exp(-0.5 * x2)


class Tracker(nn.Module):
    """Markerless 3D tracking of one person in a video (Zou et al. 2008, extended).

    Compose by injection: the parts are given, :func:`build_tracker` makes the default ones.
    The per-video appearance model is built by :meth:`initialise` (it depends on the first
    frame), and :meth:`step` advances a :class:`TrackState` by one frame.

    Args:
        config: the settings.
        skeleton: :class:`SkeletonFK` (FK/IK of the Euler chain).
        histogram: :class:`HistogramBhattacharyya` (colour bins of each frame).
        executor: threads that score tiles of candidates concurrently on the CPU (see
            :func:`torchtrack.cardboard.score_poses`), or None.
    """

    def __init__(self, config: TrackerConfig, skeleton: SkeletonFK | None = None,
                 histogram: HistogramBhattacharyya | None = None,
                 executor: Executor | None = None):
        super().__init__()
        self.config = config
        self.executor = executor
        self.probe: TruthProbe | None = None    # a developer's diagnostic (TruthProbe)
        self.skeleton = skeleton if skeleton is not None else SkeletonFK()
        self.histogram = histogram if histogram is not None else HistogramBhattacharyya()
        # Restarts tried and kept (see _restart), per pair of limbs.
        self.restarts = {part: {"tried": 0, "kept": 0} for part in ("legs", "arms")}
        self.register_buffer("rest_axis", torch.tensor(REST_AXIS), persistent=False)
        self.register_buffer("rest_sign", torch.tensor(REST_SIGN), persistent=False)

    # ----------------------------------------------------------------------------------------
    # Initialisation
    # ----------------------------------------------------------------------------------------

    @torch.inference_mode()
    def initialise(self, frame_bgr: np.ndarray, ann: Annotation, focal_px: float, *,
                   device: torch.device | str = "cpu") -> tuple[TrackModel, TrackState]:
        """Build the video's model from its annotated frame, and the first state.

        Args:
            frame_bgr: ``(H, W, 3)`` uint8, the annotated frame.
            ann: the parsed INIT.json.
            focal_px: the focal length (:func:`focal_from_annotation`).
            device: where tracking runs.
        """
        device = torch.device(device)
        cfg = self.config
        dtype = torch.float32
        height, width = frame_bgr.shape[:2]
        uv0 = torch.tensor(np.array(ann.joints_uv), dtype=dtype, device=device)
        lengths, scale = bone_lengths_from_annotation(uv0.double(), float(ann.height_m))
        lengths, scale = lengths.to(dtype), float(scale)
        widths = torch.tensor(np.array(ann.widths_px), dtype=dtype, device=device)
        frame_t = _frame_tensor(frame_bgr, device)
        gen = torch.Generator(device=device).manual_seed(cfg.seed)
        cpu_gen = torch.Generator().manual_seed(cfg.seed)
        cardboard = build_cardboard(frame_t, uv0, widths, scale, n_pixels=cfg.template_pixels,
                                    generator=cpu_gen)
        principal = (float(ann.principal_px[0]), float(ann.principal_px[1]))
        renderer = CardboardRenderer(cardboard, focal_px, principal).to(device)
        subsets, radius = [], []
        for r in range(S + 1):
            tpl = cardboard.segment(r)
            live = int((tpl.weight > 0).sum())
            p_eval = min(cfg.eval_pixels, live)
            idx = torch.multinomial((tpl.weight > 0).float().cpu(), p_eval, replacement=False,
                                    generator=cpu_gen).sort().values
            if p_eval < cfg.eval_pixels:       # pad by repeating: a dense (S+1, P_eval) tensor
                idx = idx[torch.arange(cfg.eval_pixels) % p_eval]
            subsets.append(idx)
            area = self._rect_area(ann, r, widths)
            radius.append(max(1, min(4, int(math.ceil(0.6 * math.sqrt(area / max(live, 1)))))))
        subsets = torch.stack(subsets).to(device)

        # All joints at the root's depth in the annotated frame (ALGORITHM.md section 3).
        z0 = scale * focal_px
        c = torch.tensor(principal, dtype=dtype, device=device)
        cam0 = torch.cat([(uv0 - c) * scale, uv0.new_full((J, 1), z0)], 1)
        angles0 = self.skeleton.inverse(cam0[None])[0]
        fk = self.skeleton(angles0[None], lengths, cam0[None, 0])
        templates = tuple(renderer.template(r, subsets[r]) for r in range(S + 1))
        if cfg.w_edge <= 0:                 # not scored: not computed
            templates = tuple(t.without_edges() for t in templates)
        splat_local = []
        for seg in range(S):
            tpl = renderer.template(seg)
            keep = (tpl.weight > 0) & (tpl.along > _SPLAT_ENDS) & (tpl.along < 1 - _SPLAT_ENDS)
            splat_local.append(tpl.local[keep])
        coarse = None
        if 0 < cfg.coarse_pixels < cfg.eval_pixels:
            # Its own generator: the other draws stay as without it.
            gen_c = torch.Generator().manual_seed(cfg.seed + 1)
            coarse = tuple(tpl.subset(torch.randperm(cfg.eval_pixels, generator=gen_c)[
                :cfg.coarse_pixels].sort().values.to(device)) for tpl in templates)
        chest = templates[_IDX["neck"] - 1].ref_hist
        see_through = frozenset(
            j for j in _SEE_THROUGH
            if float((templates[j - 1].ref_hist * chest).sqrt().sum()) < cfg.see_through)
        model = TrackModel(lengths, scale, float(focal_px), principal, renderer, subsets,
                           tuple(radius), (width, height), uv0, angles0, templates,
                           tuple(splat_local), coarse, see_through=see_through)
        background, known = None, None
        if cfg.foreground:
            background = frame_t.float()
            body = self._body_mask_from_rects(cardboard, height, width)
            known = ~body
        state = TrackState(frame=int(ann.frame), uv=uv0, cam=fk.joints[0], rot=fk.rotations[0],
                           angles=angles0, vel=torch.zeros_like(uv0),
                           dz_vel=uv0.new_zeros(J),
                           scores=torch.ones(J, dtype=dtype, device=device),
                           weak=torch.zeros(J, dtype=torch.long, device=device),
                           background=background, bg_known=known, generator=gen)
        return model, state

    @staticmethod
    def _rect_area(ann: Annotation, r: int, widths: torch.Tensor) -> float:
        uv = np.asarray(ann.joints_uv)
        if r == ROOT:
            hips = np.linalg.norm(uv[_IDX["l_hip"]] - uv[_IDX["r_hip"]])
            return 0.5 * float(np.linalg.norm(uv[_IDX["spine"]] - uv[0])) * max(hips, 1.0)
        j = r + 1
        return float(np.linalg.norm(uv[j] - uv[PARENTS[j]])) * float(widths[r])

    @staticmethod
    def _body_mask_from_rects(cardboard, height: int, width: int) -> torch.Tensor:
        """``(H, W)`` bool, the first frame's rectangles dilated (where the body may be)."""
        uv = cardboard.uv_px[cardboard.weight > 0]
        return _dilate(_mask_from_points(uv, height, width), 9)

    @torch.inference_mode()
    def restore(self, model: TrackModel, state: TrackState, rows: dict) -> TrackState:
        """The state after the last frame of an earlier run's results (for ``--resume``): the
        written pose, which differs from the tracked one by ``foreshortening_bias`` only.

        Args:
            rows: arrays of the earlier rows: ``joints2d (F, J, 2)``, ``joints3d (F, J, 3)``,
                ``angles (F, S, 3)`` degrees, ``scores (F, J)``, with ``F >= 1``.
        """
        like = dict(dtype=state.uv.dtype, device=state.uv.device)
        j2 = torch.as_tensor(rows["joints2d"][-1], **like)
        j3 = torch.as_tensor(rows["joints3d"][-1], **like)
        ang = torch.deg2rad(torch.as_tensor(rows["angles"][-1], **like))
        good = torch.isfinite(j2).all() and torch.isfinite(j3).all() and torch.isfinite(ang).all()
        if not bool(good):
            raise UserError("cannot resume: the last written frame has lost joints; "
                            "run again without --resume")
        fk = self.skeleton(ang[None], model.bone_lengths, j3[None, 0])
        vel = torch.zeros_like(j2)
        dz_vel = torch.zeros_like(state.dz_vel)
        if len(rows["joints2d"]) >= 2:
            prev = torch.as_tensor(rows["joints2d"][-2], **like)
            vel = torch.nan_to_num(j2 - prev)
            prev3 = torch.as_tensor(rows["joints3d"][-2], **like)
            dz_vel[0] = torch.nan_to_num(j3[0, 2] - prev3[0, 2])
        frame = int(rows["frames"][-1]) if "frames" in rows else state.frame + len(rows["joints2d"]) - 1
        walk = None
        for before, after in zip(rows["joints3d"][:-1], rows["joints3d"][1:]):
            walk = _walked(walk, torch.as_tensor(np.nan_to_num(before[0]), **like),
                           torch.as_tensor(np.nan_to_num(after[0]), **like))
        return replace(state, frame=frame, uv=j2, cam=fk.joints[0],
                       rot=fk.rotations[0], angles=ang, vel=vel, dz_vel=dz_vel,
                       scores=torch.as_tensor(np.nan_to_num(rows["scores"][-1]), **like),
                       walk=walk)

    # ----------------------------------------------------------------------------------------
    # Tracking one frame
    # ----------------------------------------------------------------------------------------

    @torch.inference_mode()
    def step(self, model: TrackModel, state: TrackState, frame_bgr: np.ndarray) -> TrackState:
        """Track one frame: ``(H, W, 3)`` uint8 BGR -> the new :class:`TrackState`."""
        width, height = model.image_size
        if frame_bgr.shape[:2] != (height, width):
            raise UserError(f"frame {state.frame + 1} is {frame_bgr.shape[1]}x"
                            f"{frame_bgr.shape[0]}, the video started at {width}x{height}")
        device = state.uv.device
        img = _frame_tensor(frame_bgr, device)
        bins = self.histogram.quantize(img)
        img_f = img.float() if state.background is not None else None
        fg = self._foreground(state, img_f)
        inf_depth = torch.full((height, width), math.inf, device=device)
        maps = prepare_frame(bins, fg=fg, depth_buffer=inf_depth, margin_m=-_OCCLUSION_M)
        # The depth map holds float16 values (see _splat_into) stored as float32, so that the
        # per-candidate lookups compare without a conversion (float16 -> float32 is exact).
        maps = replace(maps, depth=maps.depth.float())
        if model.see_through:
            maps = replace(maps, unshown=torch.zeros(maps.depth.shape, dtype=torch.bool,
                                                     device=device))
        unoccluded = replace(maps, depth=None)    # bins and foreground: never written in place

        uv = state.uv.clone()
        cam = state.cam.clone()
        rot = state.rot.clone()
        angles = state.angles.clone()
        scores = state.scores.clone()
        if self.config.torso_depth > 0:
            # The torso's rectangles as wide as the body shows, turned as it was last frame.
            model = _narrowed(model, float(_torso_width(
                _yaw(state.cam, state.rot, _TURN_PAIRS[0]), self.config.torso_depth)))

        self._track_root(model, state, maps, uv, cam, rot, scores)
        for name in TORSO_ORDER:
            j = _IDX[name]
            n_coarse, n_fine = self._counts(name)
            i = PARENTS[j]
            parent = (uv[i][None, None], cam[i][None, None], rot[i][None, None])
            placed = self._candidates(model, state, maps, (j,), *parent, n_coarse,
                                      coarse=True)
            best = placed.pick(torch.argmax(placed.total)[None])
            fine = self._candidates(model, state, maps, (j,), *parent, n_fine,
                                    around=(best.theta[None], best.ratio[None]))
            # Scored on fewer pixels, the coarse choice does not compete: the fine pass's
            # first candidate is that choice, scored on all of them.
            placed = fine if model.coarse is not None else _Placed.cat(best, fine)
            self._commit(model, maps, j, placed, int(torch.argmax(placed.total)), uv, cam, rot,
                         angles, scores)
        pose = (uv, cam, rot, angles, scores)
        cfg = self.config
        # The limbs are searched about the body as it turns (off with turn_candidates 0).
        about = (self._turn(model, state, maps, uv, cam, rot) if cfg.turn_candidates > 0
                 else state)
        # Restarts (see _restart): the arms one frame after the legs, to spread the cost.
        due = ((state.frame + 1) % cfg.restart_every if fg is not None else -1)
        for part, threshold, when in (("arms", cfg.arm_restart, 1 % cfg.restart_every),
                                      ("legs", cfg.leg_restart, 0)):
            before = maps.depth.clone() if threshold > 0 and due == when else None
            right, left = _RESTART[part][0]
            self._track_pair(model, about, maps, right, left, *pose)
            if before is not None:
                self._restart(model, about, maps, fg, part, threshold, before, *pose)

        vel = uv - state.uv
        parents = torch.tensor((0,) + PARENTS[1:], device=device)
        rel_z = cam[:, 2] - cam[parents, 2]
        dz_vel = rel_z - (state.cam[:, 2] - state.cam[parents, 2])
        dz_vel[0] = cam[0, 2] - state.cam[0, 2]         # the root's own change of depth
        weak = torch.where(scores < 0.45, state.weak + 1, torch.zeros_like(state.weak))
        new = replace(state, frame=state.frame + 1, uv=uv, cam=cam, rot=rot, angles=angles,
                      vel=vel, dz_vel=dz_vel, scores=scores, weak=weak, turn=about.turn,
                      walk=_walked(state.walk, state.cam[0], cam[0]))
        if cfg.depth_reach > 0 and cfg.depth_candidates > 0 and cfg.root_scale_search > 0:
            reach = self._reach(model, unoccluded, cam, rot)
            if state.reach is not None:
                reach = _REACH_KEEP * state.reach + (1 - _REACH_KEEP) * reach
            new = replace(new, reach=reach)
        if state.background is not None:
            new = self._update_background(new, maps, img_f)
        return new

    def _track_root(self, model, state, maps, uv, cam, rot, scores) -> None:
        """The pelvis: translation and scale search, scored with the torso held rigid.

        A quarter of the candidates is drawn about the last position, the rest about the
        predicted one; once the pelvis has matched poorly for ``weak`` frames, the last quarter
        spreads wider by ``_ROOT_LOST`` spine lengths per frame (up to four) and the motion
        prior weakens to ``1 / (1 + weak)`` of its weight: a pelvis left behind at a jump's
        take-off finds the body again (the README demo's clip)."""
        cfg = self.config
        n = cfg.root_candidates
        dev, dt = state.uv.device, state.uv.dtype
        g = state.generator
        f = model.focal_px
        c = torch.tensor(model.principal_px, dtype=dt, device=dev)
        s_prev = state.cam[0, 2] / f
        spine_px = torch.linalg.vector_norm(state.uv[_IDX["spine"]] - state.uv[0])
        speed = torch.linalg.vector_norm(state.vel[0])
        sigma = 0.08 * spine_px + 0.7 * speed + 1.0 + 2.0 * state.weak[0].clamp(max=5)
        pred = state.uv[0] + 0.8 * state.vel[0]
        noise = torch.randn(n, 2, generator=g, device=dev, dtype=dt)
        weak = state.weak[0].clamp(max=4)
        index = torch.arange(n, device=dev)[:, None]
        centre = torch.where(index < n // 4, state.uv[0], pred)
        spread = torch.where(index >= n - n // 4, sigma + _ROOT_LOST * spine_px * weak, sigma)
        cand = centre + noise * spread
        cand[0] = pred
        scale = s_prev * (1 + cfg.root_scale_search * (2 * torch.rand(n, generator=g, device=dev,
                                                                       dtype=dt) - 1))
        scale[0] = s_prev
        root_cam = torch.cat([(cand - c) * scale[:, None], (scale * f)[:, None]], 1)  # (n, 3)
        # The pelvis's rectangle and the torso's, carried at its last pose: one call.
        rotation = torch.cat([torch.eye(3, dtype=dt, device=dev).expand(n, 3, 3),
                              state.rot[_IDX["spine"]].expand(n, 3, 3)])
        pair = _rects(model, "root", (ROOT, _IDX["spine"] - 1))
        match = self._score(model, maps, pair, rotation, root_cam.repeat(2, 1)).view(2, n).mean(0)
        d2 = ((cand - pred) ** 2).sum(-1) / (sigma * _ROOT_PRIOR) ** 2
        ds2 = ((scale - s_prev) / (s_prev * max(cfg.root_scale_search, 1e-3) * 0.5)) ** 2
        total = (match - cfg.w_motion / (1 + weak) * _bounded(d2)
                 - 0.5 * cfg.w_depth * _bounded(ds2))
        best = int(torch.argmax(total))
        uv[0] = cand[best]
        cam[0] = root_cam[best]
        scores[0] = match[best]
        if cfg.depth_candidates > 0 and cfg.root_scale_search > 0:
            self._root_depth(model, state, maps, uv, cam)

    def _root_depth(self, model: TrackModel, state: TrackState, maps: FrameMaps, uv,
                    cam) -> None:
        """The root's depth (the body's scale on the image) once more, its image position
        kept: ``depth_candidates`` scales within ``root_scale_search`` of the predicted one
        (``_DEPTH_KEEP`` of last frame's change of depth carried on), each scored by the
        pelvis's rectangle with the torso's, the shoulders', the hips' and the head's carried
        rigidly at their last pose, less the root's depth prior about the prediction. The
        pelvis's and the spine's rectangles alone hardly change with a few percent of scale:
        without this a body coming towards the camera kept its first size, or shrank.

        Nor can the torso's rectangles tell a 20% change of scale once it has built up, and
        the prior then holds the lag: with ``depth_reach`` the prediction is taken up to that
        share nearer where the recent frames' :meth:`_reach` says the shins and the head run on
        past their ends (from ``_REACH_FROM``, all of it from ``_REACH_FULL``)."""
        cfg = self.config
        n = cfg.depth_candidates
        dev, dt = state.uv.device, state.uv.dtype
        f = model.focal_px
        c = torch.tensor(model.principal_px, dtype=dt, device=dev)
        s_prev = state.cam[0, 2] / f
        s_pred = (state.cam[0, 2] + _DEPTH_KEEP * state.dz_vel[0]) / f
        if cfg.depth_reach > 0 and state.reach is not None:
            # Shins and head that run on past their ends: the body is nearer than drawn.
            s_pred = s_pred * (1 - cfg.depth_reach * ((state.reach - _REACH_FROM)
                                                      / (_REACH_FULL - _REACH_FROM)).clamp(0, 1))
        scale = s_pred * (1 + cfg.root_scale_search * (2 * torch.rand(
            n, generator=state.generator, device=dev, dtype=dt) - 1))
        scale[0] = cam[0, 2] / f                 # the root search's choice
        if n > 1:
            scale[1] = s_pred
        root_cam = torch.cat([(uv[0] - c) * scale[:, None], (scale * f)[:, None]], 1)  # (n, 3)
        joints = _DEPTH_JOINTS
        rotation = torch.cat([torch.eye(3, dtype=dt, device=dev).expand(n, 3, 3)]
                             + [state.rot[j].expand(n, 3, 3) for j in joints])
        offsets = [torch.zeros(3, dtype=dt, device=dev)] + [
            state.cam[PARENTS[j]] - state.cam[0] for j in joints]
        origin = torch.cat([root_cam + o for o in offsets])
        group = _rects(model, "depth", (ROOT,) + tuple(j - 1 for j in joints))
        match = self._score(model, maps, group, rotation, origin).view(len(offsets), n).mean(0)
        ds2 = ((scale - s_pred) / (s_prev * cfg.root_scale_search * 0.5)) ** 2
        best = int(torch.argmax(match - 0.5 * cfg.w_depth * _bounded(ds2)))
        cam[0] = root_cam[best]

    def _reach(self, model: TrackModel, maps: FrameMaps, cam, rot) -> torch.Tensor:
        """How much better the shins' and the head's rectangles match ``_REACH_STRETCH`` times
        as long (run on past the ankles and the top of the head) than as placed, the least of
        the three: near 0 or above where the image shows more of all three beyond their ends,
        as when the body is drawn too small (its bones' 2D lengths capped by a depth that lags
        a body coming nearer); around -0.1 where they end as placed. The least, not the sum:
        one of them running on (a shin on a background of its colour, the head on dark hair's
        clutter) must not move the depth. Scored on ``maps`` without occluders (this frame's
        bins and foreground)."""
        rotations, origins = [], []
        for j in _REACH_JOINTS:
            stretch = torch.ones(3, dtype=rot.dtype, device=rot.device)
            stretch[REST_AXIS[j - 1]] = _REACH_STRETCH
            rotations += [rot[j][None], (rot[j] * stretch)[None]]
            origins.append(cam[PARENTS[j]].expand(2, 3))
        group = _rects(model, "reach", tuple(j - 1 for j in _REACH_JOINTS))
        match = self._score(model, maps, group, torch.cat(rotations), torch.cat(origins))
        return (match[1::2] - match[0::2]).min()

    def _turn(self, model: TrackModel, state: TrackState, maps: FrameMaps, uv, cam,
              rot) -> TrackState:
        """The body turning about its vertical axis (beyond the paper): the prediction the
        shoulders and hips are then searched about.

        A shoulder or a hip searched alone barely moves: its rectangle lies on the shirt
        whatever its foreshortening, and its priors hold it. Here both shoulders and both hips
        turn together by one angle about their parent's vertical axis (the neck's, the
        pelvis's), ``turn_candidates`` angles about last frame's turn, a quarter of them
        anywhere within ``_TURN_WIDE``; each is scored by the four rectangles together with the
        upper arms and thighs hanging from them as last frame, less a motion prior on the
        change of turn. The best becomes the returned state's last pose of those joints (the
        limbs below them moved along), with no velocity of their own, so that the limb chains
        search about the turned body; ``_TURN_KEEP`` of it is the next frame's predicted turn.
        """
        n = self.config.turn_candidates
        like = dict(generator=state.generator, dtype=state.uv.dtype, device=state.uv.device)
        last = state.turn if state.turn is not None else state.uv.new_zeros(())
        sigma = _TURN_SIGMA + 0.5 * last.abs()
        delta = last + sigma * torch.randn(n, **like)
        wide = n // 4
        if wide:
            delta[n - wide:] = (torch.rand(wide, **like) * 2 - 1) * _TURN_WIDE
        delta[0] = last
        if n > 1:
            delta[1] = 0.0
        rotations, origins, segs = [], [], []
        for pair in _TURN_PAIRS:
            p = PARENTS[pair[0]]
            joint_cam, r_glob, _ = self._turned(model, state, cam, rot, pair, delta)
            limbs = [_BELOW[j][0] for j in pair]      # the elbows (knees) below them
            rotations += [r_glob.transpose(0, 1).reshape(2 * n, 3, 3),
                          state.rot[limbs][:, None].expand(2, n, 3, 3).reshape(2 * n, 3, 3)]
            origins += [cam[p].expand(2 * n, 3), joint_cam.transpose(0, 1).reshape(2 * n, 3)]
            segs += [j - 1 for j in pair] + [j - 1 for j in limbs]
        heading = _yaw(state.cam, state.rot, _TURN_PAIRS[0]) + delta
        if self.config.torso_depth > 0:
            # The abdomen and the chest, as wide as each turn shows them (``model`` holds them
            # as wide as last frame's turn showed them).
            narrow = _torso_width(heading, self.config.torso_depth) / model.narrow
            for j in _TORSO_CARDS:
                # R diag(s): the rectangle's local axes scaled, then rotated.
                rotations.append(rot[j] * _across(j - 1, narrow).to(rot)[:, None, :])
                origins.append(cam[PARENTS[j]].expand(n, 3))
                segs.append(j - 1)
        group = _rects(model, "turn", segs)
        match = self._score(model, maps, group, torch.cat(rotations),
                            torch.cat(origins)).view(len(segs), n).mean(0)
        prior = ((delta - last) / (2 * sigma)) ** 2
        objective = match - self.config.w_motion * _bounded(prior)
        if self.config.w_facing > 0:
            objective = objective - self.config.w_facing * _facing(model, state, heading)
        best = delta[int(torch.argmax(objective))]

        # The hips take the shoulders' heading too (each in its parent's frame): the arms are
        # better evidence of a turn than the thighs, which a crouch narrows as a turn does.
        shoulders, hips = _TURN_PAIRS
        gap = _wrap(_yaw(state.cam, state.rot, shoulders) - _yaw(state.cam, state.rot, hips))
        chosen = {shoulders: best, hips: best + gap}
        f, c = model.focal_px, state.uv.new_tensor(model.principal_px)
        t_uv, t_cam, t_rot = state.uv.clone(), state.cam.clone(), state.rot.clone()
        t_ang, t_vel, t_dz = state.angles.clone(), state.vel.clone(), state.dz_vel.clone()
        for pair in _TURN_PAIRS:
            p = PARENTS[pair[0]]
            joint_cam, r_glob, ang = (x[0] for x in self._turned(model, state, cam, rot, pair,
                                                                 chosen[pair].view(1)))
            for side, j in enumerate(pair):
                new_cam = joint_cam[side]
                new_uv = f * new_cam[:2] / new_cam[2] + c
                d_cam = (new_cam - cam[p]) - (state.cam[j] - state.cam[p])
                d_uv = (new_uv - uv[p]) - (state.uv[j] - state.uv[p])
                below = [j] + list(_BELOW[j])
                t_cam[below] += d_cam
                t_uv[below] += d_uv
                t_vel[below] += t_vel[p] - t_vel[j]
                t_dz[j] = 0.0
                t_rot[j] = r_glob[side]
                t_ang[j - 1] = ang[side]
        return replace(state, uv=t_uv, cam=t_cam, rot=t_rot, angles=t_ang, vel=t_vel,
                       dz_vel=t_dz, turn=_TURN_KEEP * best)

    @staticmethod
    def _turned(model: TrackModel, state: TrackState, cam, rot, pair: tuple[int, int],
                delta: torch.Tensor):
        """Joints ``pair`` (both shoulders or both hips) as last frame about their parent,
        turned by each of ``delta (n,)`` about the parent's vertical axis, the parent placed
        as now: ``(cam (n, 2, 3), global rotation (n, 2, 3, 3), angles (n, 2, 3))``."""
        p = PARENTS[pair[0]]
        cos, sin = torch.cos(delta), torch.sin(delta)
        zero, one = torch.zeros_like(cos), torch.ones_like(cos)
        turn_y = torch.stack([cos, zero, sin, zero, one, zero, -sin, zero, cos],
                             -1).view(-1, 1, 3, 3)                                # (n, 1, 3, 3)
        grp = _group(model, pair)
        offset = (state.cam[list(pair)] - state.cam[p]) @ state.rot[p]          # (2, 3) R^T x
        bone = (turn_y @ offset[None, :, :, None])[..., 0]                        # (n, 2, 3)
        ang, r_local = segment_ik(bone, grp.axis, grp.sign.view(1, 2))
        return cam[p] + bone @ rot[p].T, rot[p] @ r_local, ang

    def _score(self, model: TrackModel, maps: FrameMaps, rect: int | TemplateGroup,
               rotation: torch.Tensor, origin: torch.Tensor, explains: bool = False
               ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """The appearance match in ``[0, 1]`` of ``M`` poses of one rectangle (or of a
        :class:`TemplateGroup`, ``M`` in equal blocks): ``(M,)``; with ``explains``, also the
        share of each pose's template on foreground no placed segment covers
        (:attr:`Scores.explains`), ``((M,), (M,))``."""
        cfg = self.config
        tpl = model.templates[rect] if isinstance(rect, int) else rect
        sc = score_poses(maps, tpl, rotation, origin, model.focal_px, model.principal_px,
                         executor=self.executor if rotation.device.type == "cpu" else None)
        if self.probe is not None:
            self.probe.scores = sc
        wsum = cfg.w_hist + cfg.w_layout + cfg.w_foreground
        app = (cfg.w_hist * sc.bhattacharyya + cfg.w_layout * sc.agreement
               + cfg.w_foreground * sc.foreground)
        if sc.edge is not None:
            app = app + cfg.w_edge * sc.edge
            wsum = wsum + cfg.w_edge
        app = app / wsum
        # What cannot be seen is neither evidence for nor against a pose: its share gets a
        # fixed, low score, so that a limb passing behind the body may stay there.
        match = app * (0.4 + 0.6 * sc.coverage) + cfg.hidden_score * (1 - sc.coverage)
        return (match, sc.explains) if explains else match

    def _candidates(self, model: TrackModel, state: TrackState, maps: FrameMaps,
                    joints: tuple[int, ...], parent_uv: torch.Tensor, parent_cam: torch.Tensor,
                    parent_rot: torch.Tensor, n: int,
                    around: tuple[torch.Tensor, torch.Tensor] | None = None,
                    spread: float = 0.3,
                    leg: tuple[torch.Tensor, torch.Tensor | None] | None = None,
                    gait: tuple[torch.Tensor, ...] | None = None,
                    girdle: tuple[torch.Tensor, torch.Tensor] | None = None,
                    coarse: bool = False) -> _Placed:
        """Draw, lift (both depth roots), pose (IK) and score candidates of ``G`` joints at once.

        The joints (one, or a left / right pair such as both elbows) share their search
        settings; each is drawn about its own parent hypotheses, and all are scored in one call.

        Args:
            joints: ``G`` joint indices.
            parent_uv, parent_cam, parent_rot: ``(G, B, 2)``, ``(G, B, 3)``, ``(G, B, 3, 3)``:
                ``B`` hypotheses of each joint's parent (1 outside a beam).
            n: 2D candidates per parent hypothesis.
            around: ``(theta, ratio)`` each ``(G, B)``: refine around these instead (a fine
                pass after a coarse one), with ``spread`` times the usual search spread.
            leg: for a knee or an ankle, ``(forward, thigh)`` of each parent hypothesis,
                ``(G, B, 3)`` unit vectors (``thigh`` None for a knee): the joint limits of
                :func:`_leg_limit` then apply.
            gait: below a shoulder or a hip while the body walks, ``(top, phase, way,
                weight)``: each parent hypothesis's shoulder or hip ``(G, B, 3)``, the other
                limb's phase ``(G,)`` (:func:`_gait_phase`), the way the body walks ``(2,)``
                and how surely ``()`` (:func:`_walking`): the gait prior then applies.
            girdle: for a hip (or a shoulder), ``(other, rest)``: the other side's bone from
                the same parent ``(G, 3)`` and how far off one line through the parent the two
                were annotated ``(G,)`` radians: the girdle prior (``w_girdle``) then holds
                them that way (:meth:`_track_chains` passes it for the hips).
            coarse: a coarse pass: scored on the ``coarse_pixels`` templates where set.

        Returns:
            :class:`_Placed` with ``M = G * B * 2n`` candidates ordered ``(G, B, root, n)``.
        """
        cfg = self.config
        gen = state.generator
        dev, dt = state.uv.device, state.uv.dtype
        name = JOINTS[joints[0]]
        grp = _group(model, joints)
        jt, it, segs = grp.joints, grp.parents, grp.segments
        g, b = parent_uv.shape[:2]
        f = model.focal_px
        k = 1.0 / f
        c = torch.tensor(model.principal_px, dtype=dt, device=dev)
        length = model.bone_lengths[segs]                                     # (G,)

        s_par = parent_cam[..., 2] / f                                        # (G, B)
        max_px = length[:, None] / s_par                                      # (G, B)
        uv_j, uv_i = state.uv[jt], state.uv[it]                               # (G, 2)
        vel_rel = state.vel[jt] - state.vel[it]
        d_prev = uv_j - uv_i
        d_pred = d_prev + 0.6 * vel_rel
        theta0 = torch.atan2(d_pred[:, 1], d_pred[:, 0])                      # (G,)
        theta_prev = torch.atan2(d_prev[:, 1], d_prev[:, 0])
        s_prev = state.cam[it, 2] / f
        r_prev = (torch.linalg.vector_norm(d_prev, dim=-1) * s_prev / length).clamp(0.02, 1.0)
        r_pred = (torch.linalg.vector_norm(d_pred, dim=-1) * s_prev / length).clamp(0.02, 1.0)
        omega = torch.atan2(torch.sin(theta0 - theta_prev), torch.cos(theta0 - theta_prev)).abs()
        weak = state.weak[jt].clamp(max=6).to(dt)
        sig_t = _SIGMA_THETA.get(name, _SIGMA_THETA_LIMB) * (1 + 0.5 * weak) + 0.7 * omega
        sig_r = (0.04 if name in _SIGMA_THETA else 0.12) * (1 + 0.5 * weak)
        col = (slice(None), None, None)                                       # (G,) -> (G, 1, 1)

        # Mixture: around the prediction, around the last pose, and a wide share (recovery).
        n_wide = max(1, n // (16 if name in _SIGMA_THETA else 6))
        n_last = n // 5
        n_pred = n - n_wide - n_last
        shape = (g, b, n)
        z1 = torch.randn(shape, generator=gen, device=dev, dtype=dt)
        z2 = torch.randn(shape, generator=gen, device=dev, dtype=dt)
        if around is not None:
            theta = around[0][..., None] + spread * sig_t[col] * z1
            ratio = _clamp_ratio(around[1][..., None] + spread * sig_r[col] * z2)
            theta[..., 0], ratio[..., 0] = around
        else:
            pos = torch.arange(n, device=dev)
            is_last = (pos >= n_pred) & (pos < n_pred + n_last)
            is_wide = pos >= n_pred + n_last
            theta = torch.where(is_last, theta_prev[col], theta0[col]) + sig_t[col] * z1
            ratio = torch.where(is_last, r_prev[col], r_pred[col]) + sig_r[col] * z2
            wide_t = theta0[col] + (torch.rand(shape, generator=gen, device=dev, dtype=dt) * 2
                                    - 1) * (math.pi if name not in _SIGMA_THETA else 0.6)
            wide_r = 0.25 + 0.75 * torch.rand(shape, generator=gen, device=dev, dtype=dt)
            theta = torch.where(is_wide, wide_t, theta)
            ratio = _clamp_ratio(torch.where(is_wide, wide_r, ratio))
            theta[..., 0], ratio[..., 0] = theta0[:, None], r_pred[:, None]  # the prediction
        probed = None
        if self.probe is not None and (around is None or self.probe.force) and n > 1:
            probed = self.probe.offer(state.frame + 1, joints, parent_uv, max_px, theta, ratio)
        cand_uv = _polar(parent_uv[:, :, None, :], theta, ratio * max_px[..., None])  # (G,B,n,2)

        # Both roots of eq. 3 -> (G, B, 2, n).
        dz, feasible = solve_child_depth(parent_uv[:, :, None, :] - c, s_par[..., None],
                                         cand_uv - c, length[col], k)
        dz = dz.permute(0, 1, 3, 2)                                           # (G, B, 2, n)
        uv_c = (cand_uv - c)[:, :, None].expand(g, b, 2, n, 2)
        z = parent_cam[..., 2, None, None] + dz
        cam_j = torch.cat([uv_c * (z / f)[..., None], z[..., None]], -1)     # (G, B, 2, n, 3)
        p_cam = parent_cam[:, :, None, None, :]
        bone = cam_j - p_cam
        # A candidate longer on the image than the bone can be (no real root) sits at the
        # vertex: pull it back to the bone's length so that every pose keeps its bone lengths
        # (the 3D output, and the BVH built from it, are then exact).
        bone = bone * (length[:, None, None, None, None]
                       / torch.linalg.vector_norm(bone, dim=-1, keepdim=True).clamp_min(1e-9))
        cam_j = p_cam + bone
        bone_par = torch.einsum("gbji,gbrnj->gbrni", parent_rot, bone)       # R^T bone
        ang, r_local = segment_ik(bone_par, grp.axis, grp.sign)
        r_glob = parent_rot[:, :, None, None] @ r_local                       # (G,B,2,n,3,3)

        m = g * b * 2 * n
        origin = p_cam.expand(g, b, 2, n, 3).reshape(m, 3)
        explain = cfg.w_explain > 0 and name not in _SIGMA_THETA      # the limbs' joints
        if maps.unshown is not None and all(j in model.see_through for j in joints):
            maps = replace(maps, see_through=True)
        scored = self._score(model, maps, grp.coarse if coarse else grp.templates,
                             r_glob.reshape(m, 3, 3), origin, explains=explain)
        match, explains = scored if explain else (scored, None)

        # Priors (each (G, B, 2, n)).
        uv_flat = cand_uv[:, :, None].expand(g, b, 2, n, 2)
        pred_abs = (parent_uv + d_pred[:, None])[:, :, None, None, :]
        sig_px = ((0.2 * max_px.mean(1) + 1.2 * torch.linalg.vector_norm(vel_rel, dim=-1) + 2.0)
                  * (1 + 0.5 * weak))
        d2 = ((uv_flat - pred_abs) ** 2).sum(-1) / (sig_px ** 2)[:, None, None, None]
        ratio_f = ratio[:, :, None].expand(g, b, 2, n)
        w_length = (cfg.w_length_torso if name in _SIGMA_THETA else
                    cfg.w_length_ankles if name.endswith("ankle") else cfg.w_length)
        l2 = ((ratio_f - r_pred[:, None, None, None])
              / (0.08 + (r_pred - r_prev).abs())[:, None, None, None]) ** 2
        # Depth carries on at its velocity, so a bone swinging through the image plane
        # (where the two roots meet) comes out on the other side, as limbs do.
        dz_pred = state.cam[jt, 2] - state.cam[it, 2] + 0.8 * state.dz_vel[jt]
        z2d = ((dz - dz_pred[:, None, None, None]) / (0.3 * length)[:, None, None, None]) ** 2
        priors = {"motion": cfg.w_motion * _bounded(d2), "length": w_length * _bounded(l2),
                  "depth": cfg.w_depth * _bounded(z2d)}
        total = match.view(g, b, 2, n) - priors["motion"] - priors["length"] - priors["depth"]
        total = total - 0.3 * (~feasible)[:, :, None, :].to(dt)
        if explains is not None:
            # Foreground no placed segment covers, explained: a limb folded onto its parent or
            # lying on the torso (both in front of them and matching as well) explains little
            # of it, the limb where it really is more; times the 2D length, so that a limb
            # shortened along its true line explains less than the whole of it.
            total = total + cfg.w_explain * explains.view(g, b, 2, n) * ratio_f
        if leg is not None and cfg.w_limits > 0:
            unit = bone / length[:, None, None, None, None]
            total = total - cfg.w_limits * _leg_limit(unit, *leg)
        if gait is not None:
            top, phase, way, weight = gait
            limb = torch.stack([model.bone_lengths[_LIMB_SEGS[j]].sum() for j in joints])
            ahead = ((cam_j - top[:, :, None, None, :])[..., [0, 2]] * way).sum(-1)
            ahead = ahead / limb[col + (None,)]
            total = total - cfg.w_gait * weight * _gait_penalty(ahead, phase[col + (None,)])
        if girdle is not None:
            # The pelvis is rigid: both hips keep the angle they were annotated at through
            # the pelvis, whichever way the body turns.
            other, rest = girdle
            away = -other / torch.linalg.vector_norm(other, dim=-1, keepdim=True).clamp_min(1e-9)
            cos = (bone * away[col + (None,)]).sum(-1) / length[:, None, None, None]
            off = torch.acos(cos.clamp(-1.0, 1.0)) - rest[col + (None,)]
            total = total - cfg.w_girdle * _bounded((off / _GIRDLE_SIGMA) ** 2)
        if name in _STIFF:
            da = ((ang - state.angles[segs][:, None, None, None]) / 0.12) ** 2
            total = total - 0.1 * cfg.torso_stiffness * _bounded(da.sum(-1))
        if probed is not None:
            total = self.probe.record(probed, joints, parent_uv, cand_uv,
                                      match.view(g, b, 2, n), priors, total)
        theta_f = theta[:, :, None].expand(g, b, 2, n)
        return _Placed(uv_flat.reshape(m, 2), cam_j.reshape(m, 3), r_glob.reshape(m, 3, 3),
                       ang.reshape(m, 3), total.reshape(m), match, theta_f.reshape(m),
                       ratio_f.reshape(m))

    def _counts(self, name: str) -> tuple[int, int]:
        """Candidates of joint ``name``'s coarse pass and of the fine pass around its best.
        The torso's joints (spine, neck, head, shoulders, hips), searched over a narrow range,
        get ``torso_share`` of ``candidates``."""
        n = self.config.candidates
        if name in _SIGMA_THETA:
            n = max(12, int(round(n * self.config.torso_share)))
        fine = max(4, int(round(0.35 * n)))
        return max(4, n - fine), fine

    def _track_chains(self, model, state, maps, chains: tuple[tuple[int, ...], ...], uv, cam,
                      rot, angles, scores) -> torch.Tensor:
        """``G`` limb chains at once (one, or a right / left pair), each by beam search: the
        joints' poses that score best together.

        Each level keeps ``beam`` hypotheses per chain (with back-pointers); every hypothesis
        gets an equal share of the level's candidates. After the best path is chosen, each
        joint is refined in turn around its choice, its parent fixed. The chains of a pair are
        scored in the same calls but do not see each other: ``maps`` then holds one depth map
        per chain (:meth:`FrameMaps.with_group_depths`). Returns each chain's summed score,
        ``(G,)``.
        """
        cfg = self.config
        g = len(chains)
        parents = [PARENTS[chain[0]] for chain in chains]
        chain_total = uv.new_zeros(g)
        zeros = uv.new_zeros(g)
        hyp = _Placed(uv[parents], cam[parents], rot[parents], angles.new_zeros(g, 3),
                      zeros, zeros, zeros, zeros)
        acc = uv.new_zeros(g, 1)                    # (G, B) summed score of each hypothesis
        offsets = torch.arange(g, device=uv.device)[:, None]
        # Legs: the joint limits need each hypothesis's hip (for the body's forward direction);
        # while the body walks, the gait prior each hypothesis's hip or shoulder.
        legs = chains[0] in _LEGS
        if legs:
            side = uv.new_tensor([1.0 if chain == _LEGS[1] else -1.0 for chain in chains])
            body = (cam[0], cam[_IDX["spine"]])
        walking = _walking(model, state) if cfg.w_gait > 0 else None
        if walking is not None:
            weight, move = walking
            way = move / torch.linalg.vector_norm(move).clamp_min(1e-9)   # unit (x, z)
            phase = _gait_phase(model, state, chains, way)
        girdle = None
        if legs and cfg.w_girdle > 0:
            # Drawn together, each side sees the other's predicted (turned) bone; drawn alone,
            # the other's as placed this frame. (The shoulders' too cost kick's arms 1.4 px.)
            src = state.cam if g > 1 else cam
            hips = [chain[0] for chain in chains]
            other = [_PARTNER[j] for j in hips]
            girdle = (src[other] - src[parents], _girdle_rest(model, hips))
        hip_cam = None                              # (G, B, 3) the hip (shoulder) of each
        #                                             hypothesis
        levels, tops, backs = [], [], []
        for depth, joints in enumerate(zip(*chains)):
            b = acc.shape[1]
            n_coarse = self._counts(JOINTS[joints[0]])[0]
            leg = gait = None
            if legs and depth > 0:
                leg = _leg_context(hip_cam, hyp.cam.view(g, b, 3), depth, side, *body)
            if walking is not None and depth > 0:
                gait = (hip_cam, phase, way, weight)
            placed = self._candidates(model, state, maps, joints, hyp.uv.view(g, b, 2),
                                      hyp.cam.view(g, b, 3), hyp.rot.view(g, b, 3, 3),
                                      max(8, n_coarse // b), leg=leg, gait=gait,
                                      girdle=girdle if depth == 0 else None, coarse=True)
            per = placed.total.shape[0] // (g * b)
            total = acc.repeat_interleave(per, 1) + placed.total.view(g, b * per)  # (G, B per)
            keep = 1 if depth == len(chains[0]) - 1 else min(cfg.beam, total.shape[1])
            top = torch.topk(total, keep, dim=1).indices                      # (G, keep)
            flat = top + offsets * (b * per)        # rows of ``placed``
            levels.append(placed)
            tops.append(flat)
            backs.append(top // per)                # each kept one's parent hypothesis
            hyp, acc = placed.pick(flat.reshape(-1)), total.gather(1, top)
            if legs or walking is not None:
                hip_cam = (hyp.cam.view(g, -1, 3) if depth == 0 else
                           hip_cam.gather(1, backs[-1][..., None].expand(-1, -1, 3)))
        # Back-track the best path of each chain from the single survivor of its last level.
        chosen = [None] * len(chains[0])
        k = torch.zeros(g, 1, dtype=torch.long, device=uv.device)
        for depth in range(len(chosen) - 1, -1, -1):
            chosen[depth] = levels[depth].pick(tops[depth].gather(1, k).reshape(-1))
            k = backs[depth].gather(1, k)
        for depth, joints in enumerate(zip(*chains)):
            par = [PARENTS[j] for j in joints]
            best = chosen[depth]                    # (G,) rows
            if depth > 0:
                # Re-express the choice about the (refined) parent, then refine.
                d = best.uv - uv[par]
                around = (torch.atan2(d[:, 1], d[:, 0])[:, None], best.ratio[:, None])
            else:
                around = (best.theta[:, None], best.ratio[:, None])
            leg = gait = None
            if depth > 0 and (legs or walking is not None):
                roots = cam[[chain[0] for chain in chains]][:, None]   # (G, 1, 3) hips, shoulders
            if legs and depth > 0:
                leg = _leg_context(roots, cam[par][:, None], depth, side, *body)
            if walking is not None and depth > 0:
                gait = (roots, phase, way, weight)
            fine = self._candidates(model, state, maps, joints, uv[par][:, None],
                                    cam[par][:, None], rot[par][:, None],
                                    self._counts(JOINTS[joints[0]])[1],
                                    around=around, leg=leg, gait=gait,
                                    girdle=girdle if depth == 0 else None)
            totals = fine.total.view(g, -1)
            pick = torch.argmax(totals, 1)
            best_total = totals.gather(1, pick[:, None])[:, 0]
            # The coarse choice competes too, where it was scored on the same pixels.
            compete = depth == 0 and model.coarse is None
            if compete:
                take_coarse = best.total >= best_total
                best_total = torch.where(take_coarse, best.total, best_total)
            chain_total = chain_total + best_total
            rows = (pick + offsets[:, 0] * totals.shape[1]).tolist()
            coarse = take_coarse.tolist() if compete else [False] * g
            for gi, j in enumerate(joints):
                source, row = (best, gi) if coarse[gi] else (fine, rows[gi])
                self._commit(model, maps.group_depth(gi) if g > 1 else maps, j, source, row,
                             uv, cam, rot, angles, scores)
        return chain_total

    def _track_pair(self, model, state, maps, right: tuple[int, ...], left: tuple[int, ...],
                    uv, cam, rot, angles, scores) -> None:
        """Both arms (or legs): both placed in the same calls, each without seeing the other;
        then, where the two claim the same pixels (limbs of one colour swapping or collapsing
        onto one another), the better of "keep the right, re-place the left on its claims" and
        the converse."""
        pose = (uv, cam, rot, angles, scores)
        base = maps.depth
        pair = maps.with_group_depths(2)
        totals = self._track_chains(model, state, pair, (right, left), *pose)
        after_r, after_l = pair.group_depth(0).depth, pair.group_depth(1).depth
        only_r, only_l = after_r < base, after_l < base
        overlap = float((only_r & only_l).sum())
        if overlap <= 0.2 * max(1.0, float(torch.minimum(only_r.sum(), only_l.sum()))):
            torch.minimum(after_l, after_r, out=maps.depth)
            return
        t_r, t_l = totals.tolist()
        pose_both = [t.clone() for t in pose]
        # Option A: keep the left, re-place the right where the left is not.
        maps.depth.copy_(after_l)
        t_a = t_l + float(self._track_chains(model, state, maps, (right,), *pose)[0])
        pose_a = [t.clone() for t in pose]
        depth_a = maps.depth.clone()
        # Option B: keep the right, re-place the left where the right is not.
        for t, saved in zip(pose, pose_both):
            t.copy_(saved)
        maps.depth.copy_(after_r)
        t_b = t_r + float(self._track_chains(model, state, maps, (left,), *pose)[0])
        if t_a > t_b:
            for t, saved in zip(pose, pose_a):
                t.copy_(saved)
            maps.depth.copy_(depth_a)

    def _unexplained(self, model: TrackModel, maps: FrameMaps, fg: torch.Tensor, part: str,
                     uv: torch.Tensor, cam: torch.Tensor) -> tuple[float, float]:
        """``(foreground, the share no placed segment explains)`` in the box a pair of limbs
        can reach: for ``"legs"`` one leg's length below and beside the pelvis, for ``"arms"``
        one arm's length beside the neck, from half of it above the neck down to the pelvis.

        Foreground is counted as ``2 p - 1`` of the probability ``p`` where above one half:
        where the background was never seen (``p = 0.5``) there is no evidence either way.
        """
        height, width = fg.shape
        pair, centre, _ = _RESTART[part]
        chain = pair[0][1:] if part == "legs" else pair[0]
        reach = (float(model.bone_lengths[[j - 1 for j in chain]].sum())
                 * model.focal_px / float(cam[centre, 2]))
        u, v = uv[centre].tolist()
        x0, x1 = max(0, int(u - reach)), min(width, int(u + reach) + 1)
        if part == "legs":
            y0, y1 = max(0, int(v)), min(height, int(v + 1.1 * reach) + 1)
        else:
            y0, y1 = max(0, int(v - 0.5 * reach)), min(height, int(uv[0, 1]) + 1)
        box = (fg[y0:y1, x0:x1] * 2 - 1).clamp_min_(0)
        placed = torch.isfinite(maps.depth.view(height + 2, width + 2)[1 + y0:1 + y1,
                                                                         1 + x0:1 + x1])
        total = float(box.sum())
        return total, float(box.masked_fill_(placed, 0).sum()) / max(total, 1e-9)

    def _restart(self, model: TrackModel, state: TrackState, maps: FrameMaps, fg: torch.Tensor,
                 part: str, threshold: float, before: torch.Tensor, uv, cam, rot, angles,
                 scores) -> None:
        """Self-recovery of a pair of limbs (``part``: ``"legs"`` or ``"arms"``): where they
        leave at least ``threshold`` (``leg_restart`` / ``arm_restart``) of the foreground they
        can reach unexplained, place them again as if the last frame had shown them as annotated
        (hanging from this frame's pelvis or neck, at rest; the arms searched as widely as
        after three poor frames, see ``_RESTART``; with ``turn_candidates`` on, the shoulders
        or hips keep the body's turn and only the limbs below them are put at rest: reset to
        the frontal annotation, a body seen side-on lost its turn at every restart), and keep
        whichever placement scores better,
        counting the six joints' match plus ``_EXPLAIN_WEIGHT`` times the share of that
        foreground explained.

        Legs folded up against the hips, or both lying on one leg, match their own colours as
        well as legs in the right place (measured on kick: within 0.05 per joint), and the
        motion priors hold them there; only what they leave unexplained tells them apart.
        ``before``: the depth map as it was before the pair was placed.
        """
        total, left = self._unexplained(model, maps, fg, part, uv, cam)
        if total <= 0 or left < threshold:
            return
        count = self.restarts[part]
        count["tried"] += 1
        pair, c, spread = _RESTART[part]
        joints = list(pair[0] + pair[1])
        kept = float(scores[joints].sum()) + _EXPLAIN_WEIGHT * (1 - left)
        pose = (uv, cam, rot, angles, scores)
        saved = [t.clone() for t in pose]
        saved_depth = maps.depth.clone()
        # The rest pose about this frame's pelvis (neck), at its depth, still.
        offsets = model.init_uv[joints] - model.init_uv[c]                   # (6, 2) pixels
        s_now = float(cam[c, 2]) / model.focal_px
        rest_uv, rest_cam = state.uv.clone(), state.cam.clone()
        rest_uv[c], rest_cam[c] = uv[c], cam[c]
        rest_uv[joints] = uv[c] + offsets * (model.root_scale / s_now)
        rest_cam[joints] = cam[c] + torch.cat([offsets * model.root_scale,
                                               offsets.new_zeros(len(joints), 1)], 1)
        if self.config.turn_candidates > 0:
            # The body's turn stays: only the limbs below the shoulders (hips) restart.
            for chain in pair:
                first, below = chain[0], list(chain[1:])
                p = PARENTS[first]
                rel_uv = model.init_uv[below] - model.init_uv[first]
                rest_uv[first] = uv[p] + state.uv[first] - state.uv[p]
                rest_cam[first] = cam[p] + state.cam[first] - state.cam[p]
                rest_uv[below] = rest_uv[first] + rel_uv * (model.root_scale / s_now)
                rest_cam[below] = rest_cam[first] + torch.cat(
                    [rel_uv * model.root_scale, rel_uv.new_zeros(len(below), 1)], 1)
        still = [c] + joints
        vel, dz_vel, weak = state.vel.clone(), state.dz_vel.clone(), state.weak.clone()
        vel[still], dz_vel[still], weak[joints] = 0, 0, spread
        rest = replace(state, uv=rest_uv, cam=rest_cam, vel=vel, dz_vel=dz_vel, weak=weak)
        maps.depth.copy_(before)
        self._track_pair(model, rest, maps, pair[0], pair[1], *pose)
        _, left_again = self._unexplained(model, maps, fg, part, uv, cam)
        if float(scores[joints].sum()) + _EXPLAIN_WEIGHT * (1 - left_again) > kept:
            count["kept"] += 1
            return
        for t, old in zip(pose, saved):
            t.copy_(old)
        maps.depth.copy_(saved_depth)

    def _commit(self, model, maps, j: int, placed: _Placed, best: int, uv, cam, rot, angles,
                scores) -> None:
        """Accept candidate ``best`` of joint ``j`` and splat its template into the depth map."""
        uv[j] = placed.uv[best]
        cam[j] = placed.cam[best]
        rot[j] = placed.rot[best]
        angles[j - 1] = placed.angles[best]
        scores[j] = placed.match[best]
        seg = j - 1
        pix_uv, pix_z = _deform(model.splat_local[seg], placed.rot[best][None],
                                        cam[PARENTS[j]][None], model.focal_px,
                                        model.principal_px)
        _splat_into(maps, pix_uv[0], pix_z[0] - _OCCLUSION_M, model.splat_radius[seg],
                    model.templates[seg].part_bins if JOINTS[j] in TORSO_ORDER else None)

    # ----------------------------------------------------------------------------------------
    # Foreground
    # ----------------------------------------------------------------------------------------

    def _foreground(self, state: TrackState, img: torch.Tensor) -> torch.Tensor | None:
        """``(H, W)`` foreground probability from the background model, or None.

        ``img``: ``(H, W, 3)`` float frame. In place on fresh tensors, and the known pixels'
        mean from the full sum (no boolean indexing), one host sync in all.
        """
        if state.background is None:
            return None
        diff2 = torch.sub(img, state.background).square_().sum(-1)         # (H, W)
        # 1 - exp(-d2 / c), written in place: -d2 / c == d2 / -c exactly.
        fg = diff2.div_(-(2 * 3 * 14.0 ** 2)).exp_().neg_().add_(1.0)
        known = state.bg_known
        fg.masked_fill_(~known, 0.5)
        # A moving camera (most known background changed) makes the model useless.
        n_known = known.sum()
        known_sum = fg.sum() - 0.5 * (known.numel() - n_known)
        if bool((n_known > 0) & (known_sum > 0.5 * n_known)):
            return None
        return fg

    def _update_background(self, state: TrackState, maps: FrameMaps,
                           img: torch.Tensor) -> TrackState:
        """Blend the ``(H, W, 3)`` float frame into the background where the body is not.

        Every ``_BG_EVERY`` frames (a background changes slowly); the body mask is the placed
        segments' depth map, dilated at a quarter of the resolution (cheap, and generous).
        """
        if state.frame % _BG_EVERY:
            return state
        height, width = state.background.shape[:2]
        placed = torch.isfinite(maps.depth.view(height + 2, width + 2)[1:-1, 1:-1])
        body = _dilate_coarse(placed, 4, 5)
        free = ~body
        alpha = 0.15
        first = free & ~state.bg_known
        bg = torch.where(free[..., None], (1 - alpha) * state.background + alpha * img,
                         state.background)
        bg = torch.where(first[..., None], img, bg)
        return replace(state, background=bg, bg_known=state.bg_known | free)

    # ----------------------------------------------------------------------------------------
    # Output
    # ----------------------------------------------------------------------------------------

    @torch.inference_mode()
    def outputs(self, model: TrackModel, state: TrackState
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One results row: ``joints2d (J, 2)`` px, ``joints3d (J, 3)`` m, ``angles (S, 3)``
        degrees ``(z, y, x)``, ``scores (J,)``."""
        cam, angles = state.cam, state.angles
        if self.config.foreshortening_bias > 0:
            cam = _unleaned(cam, model.bone_lengths.to(cam), self.config.foreshortening_bias)
            angles = inverse_kinematics(cam[None], state.rot[0][None])[0]
        return (state.uv.detach().cpu().double().numpy(),
                cam.detach().cpu().double().numpy(),
                torch.rad2deg(angles).detach().cpu().double().numpy(),
                state.scores.clamp(0, 1).detach().cpu().double().numpy())


def _torso_width(heading: torch.Tensor, depth_ratio: float) -> torch.Tensor:
    """The width an elliptic section (depth ``depth_ratio`` of its breadth) shows turned by
    ``heading`` radians from facing the camera, over its breadth (beyond the paper, whose
    flat cards keep their width as the body turns)."""
    return torch.sqrt(torch.cos(heading) ** 2 + (depth_ratio * torch.sin(heading)) ** 2)


def _across(seg: int, narrow: torch.Tensor | float) -> torch.Tensor:
    """``(..., 3)`` per-axis scale of segment ``seg``'s rest frame that makes its rectangle
    ``narrow`` times as wide (across its bone) and keeps its length."""
    narrow = torch.as_tensor(narrow)
    s = torch.ones(narrow.shape + (3,), dtype=narrow.dtype, device=narrow.device)
    s[..., 1 - REST_AXIS[seg]] = narrow
    return s


def _narrowed(model: TrackModel, narrow: float) -> TrackModel:
    """``model`` for one frame, with the abdomen's and the chest's rectangles (their scored
    pixels, edge pairs and splatted pixels) ``narrow`` times as wide."""
    if abs(narrow - 1) < 0.005:
        return model
    segs = [j - 1 for j in _TORSO_CARDS]

    def scaled(tpl: Template, seg: int) -> Template:
        s = _across(seg, narrow).to(tpl.local)
        edges = None if tpl.edge_h is None else tpl.edge_h[:3].T * s
        return Template.make(tpl.local * s, tpl.colors, tpl.bins, tpl.weight, tpl.along,
                             tpl.ref_hist, edges)

    def swap(tpls):
        return None if tpls is None else tuple(
            scaled(t, i) if i in segs else t for i, t in enumerate(tpls))
    splat = tuple(x * _across(i, narrow).to(x) if i in segs else x
                  for i, x in enumerate(model.splat_local))
    return replace(model, templates=swap(model.templates), coarse=swap(model.coarse),
                   splat_local=splat, groups={}, narrow=narrow)


def _yaw(cam: torch.Tensor, rot: torch.Tensor, pair: tuple[int, int]) -> torch.Tensor:
    """The heading ``()`` of the line from joint ``pair[0]`` to ``pair[1]`` (right to left)
    in the xz plane of their parent's frame: turning both by ``d`` (``Tracker._turned``) adds
    ``d`` to it."""
    v = (cam[pair[1]] - cam[pair[0]]) @ rot[PARENTS[pair[0]]]
    return torch.atan2(-v[2], v[0])


def _facing(model: TrackModel, state: TrackState, heading: torch.Tensor) -> torch.Tensor:
    """The facing prior's penalty in ``[0, 1]`` of each ``heading`` (``(n,)``, see
    :func:`_yaw`): people walk forwards. A body facing ``h`` faces ``(-sin h, -cos h)`` in the
    camera's xz plane; the pelvis's sustained motion there (``TrackState.walk``) gives the way
    it walks. The penalty is ``(1 - cos)`` of the angle between the two, halved, and scaled by
    how fast the pelvis keeps moving: nothing below ``_FACING_SLOW`` spine lengths a frame
    (swaying, a kick's weight shifting, turning on the spot), all of it from ``_FACING_FAST``
    (walking: about 0.12). A turn and its mirror image (the same heading's other sign) look
    alike; a body walking away to one side tells them apart."""
    walking = _walking(model, state)
    if walking is None:
        return torch.zeros_like(heading)
    weight, (move_x, move_z) = walking
    walks = torch.atan2(-move_x, -move_z)
    return weight * 0.5 * (1 - torch.cos(heading - walks))


def _walking(model: TrackModel, state: TrackState
             ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """How surely the body walks, ``()`` in ``[0, 1]`` (0 below ``_FACING_SLOW`` spine lengths
    a frame of the pelvis's sustained motion, 1 from ``_FACING_FAST``), and that motion, ``(x,
    z)`` in the camera's xz plane (:attr:`TrackState.walk`); None before the pelvis has
    moved."""
    if state.walk is None:
        return None
    move_x, move_z = state.walk
    speed = torch.sqrt(move_x ** 2 + move_z ** 2) / model.bone_lengths[_IDX["spine"] - 1]
    weight = ((speed - _FACING_SLOW) / (_FACING_FAST - _FACING_SLOW)).clamp(0, 1)
    return weight, state.walk


def _gait_phase(model: TrackModel, state: TrackState, chains: tuple[tuple[int, ...], ...],
                way: torch.Tensor) -> torch.Tensor:
    """``(G,)`` how far the other limb of each chain's pair (the left arm for the right arm)
    reached ahead of its shoulder or hip along the way the body walks last frame, in limb
    lengths."""
    others = [_OTHER[chain] for chain in chains]
    ahead = ((state.cam[[o[-1] for o in others]] - state.cam[[o[0] for o in others]])
             [:, [0, 2]] * way).sum(-1)
    return ahead / torch.stack([model.bone_lengths[_LIMB_SEGS[o[-1]]].sum() for o in others])


def _gait_penalty(ahead: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
    """The gait prior's penalty in ``[0, 1]``: a limb's joint ``ahead`` of its shoulder or hip
    (in limb lengths) while the other limb of its pair was ahead by ``phase``, or both behind.
    Walking, the two legs swing against each other, and so do the arms (in the suite's walk
    and walk_turn the legs in every frame, the arms in 98% and 91%); nothing where either is
    near the body's vertical (the limbs passing each other), all of it once the product
    reaches ``_GAIT_FULL``."""
    return (ahead * phase / _GAIT_FULL).clamp(0, 1)


def _walked(walk: torch.Tensor | None, before: torch.Tensor, after: torch.Tensor
            ) -> torch.Tensor:
    """:attr:`TrackState.walk` after the pelvis moved from ``before`` to ``after`` (camera
    metres, ``(3,)``): ``_WALK_KEEP`` of the old average, the rest of this move (its depth
    halved)."""
    move = torch.stack([after[0] - before[0], 0.5 * (after[2] - before[2])])
    return (1 - _WALK_KEEP) * move if walk is None else _WALK_KEEP * walk + (1 - _WALK_KEEP) * move


def _girdle_rest(model: TrackModel, joints: list[int]) -> torch.Tensor:
    """``(G,)`` how far off one line through their parent each of ``joints`` (shoulders or
    hips) and the other side were annotated, radians (one depth: the image's angle)."""
    uv = model.init_uv
    par = [PARENTS[j] for j in joints]
    mine = uv[joints] - uv[par]
    theirs = uv[[_PARTNER[j] for j in joints]] - uv[par]
    cos = -(mine * theirs).sum(-1) / (torch.linalg.vector_norm(mine, dim=-1)
                                      * torch.linalg.vector_norm(theirs, dim=-1)).clamp_min(1e-9)
    return torch.acos(cos.clamp(-1.0, 1.0))


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Angles to ``(-pi, pi]``."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def _mask_from_points(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``(H, W)`` bool with the nearest pixels of ``uv (M, 2)`` set."""
    pix = torch.floor(uv + 0.5).long()
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < width) & (pix[:, 1] >= 0) & (pix[:, 1] < height)
    mask = torch.zeros(height * width, dtype=torch.bool, device=uv.device)
    mask[pix[ok, 1] * width + pix[ok, 0]] = True
    return mask.view(height, width)


def _dilate_coarse(mask: torch.Tensor, factor: int, size: int) -> torch.Tensor:
    """Dilation by about ``factor * size`` pixels, computed on a ``factor``-times smaller grid."""
    height, width = mask.shape
    x = mask[None, None].float()
    small = nn.functional.max_pool2d(x, factor, stride=factor, ceil_mode=True)
    small = nn.functional.max_pool2d(small, size, stride=1, padding=size // 2)
    big = small[0, 0].repeat_interleave(factor, 0).repeat_interleave(factor, 1)
    return big[:height, :width] > 0


def _dilate(mask: torch.Tensor, size: int) -> torch.Tensor:
    """Binary dilation of an ``(H, W)`` bool mask by a ``size x size`` square."""
    x = mask[None, None].to(torch.uint8 if mask.device.type == "cpu" else torch.float16)
    x = x.float() if mask.device.type == "cpu" else x
    # Separable: a row pass then a column pass, 2 * size instead of size^2 comparisons.
    x = nn.functional.max_pool2d(x, (1, size), stride=1, padding=(0, size // 2))
    x = nn.functional.max_pool2d(x, (size, 1), stride=1, padding=(size // 2, 0))
    return x[0, 0] > 0


def _splat_into(maps: FrameMaps, uv: torch.Tensor, values: torch.Tensor, radius: int,
                own: torch.Tensor | None = None) -> None:
    """Write ``min(map, value)`` over a ``(2r+1)^2`` square around each point into the padded
    depth map of ``maps`` (in place: the maps belong to this frame's step). Values are rounded
    to float16 first (the :class:`FrameMaps` depth precision), whatever the map's dtype.

    Where ``maps.unshown`` is kept, each pixel this write makes nearer is marked there: unshown
    where the frame shows none of the segment's own colours ``own`` (``(K + 1,)`` bool, a
    torso segment's :attr:`Template.part_bins`), shown wherever ``own`` is None (a limb)."""
    width, height = maps.width, maps.height
    off = _square_offsets(radius, uv.device, uv.dtype)                         # (D, 2)
    pts = (uv[:, None, :] + off[None]).reshape(-1, 2)                          # (M*D, 2)
    u = torch.floor(pts[:, 0] + 0.5).long()
    v = torch.floor(pts[:, 1] + 0.5).long()
    ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    # Points outside the frame write inf (a no-op under amin) at index 0: no boolean indexing.
    flat = torch.where(ok, (v + 1) * (width + 2) + (u + 1), 0)
    vals = values.to(torch.float16).to(maps.depth.dtype)[:, None].expand(-1, off.shape[0])
    vals = vals.reshape(-1).masked_fill(~ok, math.inf)
    if maps.unshown is not None and maps.depth.numel() == maps.unshown.numel():
        index = flat.index_select(0, (vals < maps.depth.index_select(0, flat)).nonzero()[:, 0])
        if own is None:
            mark = torch.zeros_like(index, dtype=torch.bool)
        else:
            mark = ~own.index_select(0, maps.bins.index_select(0, index).long())
        maps.unshown.index_put_((index,), mark)
    maps.depth.scatter_reduce_(0, flat, vals, reduce="amin")


_OFFSETS: dict = {}


def _square_offsets(radius: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``((2r+1)^2, 2)`` pixel offsets of a square, row by row (cached: a constant)."""
    key = (radius, device, dtype)
    if key not in _OFFSETS:
        r = torch.arange(-radius, radius + 1, device=device, dtype=dtype)
        _OFFSETS[key] = torch.stack(torch.meshgrid(r, r, indexing="xy"), -1).reshape(-1, 2)
    return _OFFSETS[key]


PROBED_PRIORS = ("motion", "length", "depth")    # the priors whose costs TruthProbe records
_FORCE_BONUS = 10.0     # TruthProbe.force: far above any match (at most 1) less the priors
# The terms TruthProbe records, and the Scores fields they are: the match's, and the
# foreground explained (``w_explain``, added to the limbs' totals beside the priors).
PROBED_TERMS = {"hist": "bhattacharyya", "layout": "agreement", "coverage": "coverage",
                "foreground": "foreground", "edge": "edge", "explains": "explains"}


@dataclass
class TruthProbe:
    """A developer's diagnostic (beyond the paper): is a joint lost to the search or to the
    model? Set as ``tracker.probe``, it offers the true position of ``joints`` as one more
    candidate (in place of one random draw, about every parent hypothesis, with both depth
    roots) in each of their coarse passes, and records how it scored beside the best
    candidate. A truth that matches better but is chosen only when offered is a search failure;
    a truth that matches worse than what is chosen is the model's (``tools/probe_truth.py``).

    Fields:
        truth: ``(F, J, 2)`` the true joints in the tracker's pixels, by frame index.
        joints: the joint indices offered.
        take: False to score the offered candidate but never choose it (the track then runs
            as it would without the truth, but for the one draw it replaces).
        force: True to place the joints on their truth instead (the offer's better root,
            :data:`_FORCE_BONUS` above every other draw, offered in the fine passes too, whose
            rows follow the coarse pass's): how well the rest of the body is tracked once
            these joints are right.
        rows: one per probed joint and coarse pass: ``(frame, joint, parent u, parent v,
            offered u, offered v, match nearer root, match farther root, total nearer, total
            farther, best u, best v, best match, best total, then for the motion,
            foreshortening and depth priors (:data:`PROBED_PRIORS`) each its cost to the offer
            at its better-scoring root and to the best, then the same two for each term of
            the match and the foreground explained (:data:`PROBED_TERMS`: histogram, layout,
            coverage, foreground, edge, explains; NaN where not scored))``: the offered
            candidate's about the best parent hypothesis (the truth, or where the bone cannot
            reach it from that parent the nearest point it can), the best over all candidates
            but the offered ones (the pass's best, before the fine pass refines it); a frame's
            later passes (a pair placed again, a restart) add rows after its first. Where a
            pair is placed together and only one of it is probed, the other is drawn as ever.
        scores: the last :class:`~torchtrack.cardboard.Scores` the tracker computed (it sets
            them), whose terms :meth:`record` reads.
    """
    truth: np.ndarray
    joints: frozenset
    take: bool = True
    rows: list = field(default_factory=list)
    scores: object = None
    force: bool = False

    def offer(self, frame: int, joints: tuple[int, ...], parent_uv: torch.Tensor,
              max_px: torch.Tensor, theta: torch.Tensor, ratio: torch.Tensor) -> int | None:
        """Write the truth into draw 1 of ``theta`` / ``ratio`` ``(G, B, n)`` in place for the
        probed ones of ``joints`` at a frame with truth; returns ``frame`` or None."""
        rows = self._probed(joints)
        if frame >= len(self.truth) or not rows:
            return None
        true = self.truth[frame][[joints[g] for g in rows]]
        if not np.isfinite(true).all():
            return None
        d = parent_uv.new_tensor(true)[:, None, :] - parent_uv[rows]             # (G', B, 2)
        theta[rows, :, 1] = torch.atan2(d[..., 1], d[..., 0])
        ratio[rows, :, 1] = _clamp_ratio(torch.linalg.vector_norm(d, dim=-1) / max_px[rows])
        return frame

    def record(self, frame: int, joints: tuple[int, ...], parent_uv: torch.Tensor,
               cand_uv: torch.Tensor, match: torch.Tensor, priors: dict,
               total: torch.Tensor) -> torch.Tensor:
        """Record draw 1's scores (``match``, ``total`` and the costs ``priors[name]`` of
        :data:`PROBED_PRIORS`, each ``(G, B, 2, n)``; ``parent_uv`` ``(G, B, 2)``, ``cand_uv``
        ``(G, B, n, 2)``); returns ``total``, the offered draws put out of reach unless
        ``take``, or with ``force`` each one's better root raised above every other draw."""
        rows = self._probed(joints)
        others = total.clone()
        others[rows, ..., 1] = -math.inf
        g_all, b, _, n = total.shape
        terms = {name: getattr(self.scores, field_) for name, field_ in PROBED_TERMS.items()}
        terms = {name: (torch.full_like(match, math.nan) if t is None else t.view(g_all, b, 2, n))
                 for name, t in terms.items()}
        for g in rows:
            best = int(torch.argmax(others[g]))
            best_uv = cand_uv[g].unsqueeze(1).expand(-1, 2, -1, -1).reshape(-1, 2)[best]
            root = int(torch.argmax(total[g, 0, :, 1]))
            self.rows.append((frame, joints[g], *parent_uv[g, 0].tolist(),
                              *cand_uv[g, 0, 1].tolist(), *match[g, 0, :, 1].tolist(),
                              *total[g, 0, :, 1].tolist(), *best_uv.tolist(),
                              float(match[g].reshape(-1)[best]),
                              float(others[g].reshape(-1)[best]),
                              *(float(x) for name in PROBED_PRIORS for x in (
                                  priors[name][g, 0, root, 1], priors[name][g].reshape(-1)[best])),
                              *(float(x) for t in terms.values() for x in (
                                  t[g, 0, root, 1], t[g].reshape(-1)[best]))))
        if self.force:
            # Each parent hypothesis's offer at its better root outscores every other draw.
            total = total.clone()
            near = total[rows, :, :, 1]                                        # (G', B, 2)
            far = (near[..., 1] > near[..., 0]).long()
            bonus = torch.zeros_like(near).scatter_(-1, far[..., None], _FORCE_BONUS)
            total[rows, :, :, 1] = near + bonus
            return total
        return total if self.take else others

    def _probed(self, joints: tuple[int, ...]) -> list[int]:
        return [g for g, j in enumerate(joints) if j in self.joints]


def build_tracker(config: TrackerConfig | None = None):
    """The default tracker for ``config`` (the config builder of STYLE.md's habit 7): a
    :class:`Tracker`, or with ``config.ensemble`` above 1 an
    :class:`~torchtrack.ensemble.EnsembleTracker` of that many, seeds ``seed, seed + 1, ...``,
    stepped in ``config.workers`` processes (0: one per CPU core, up to ``ensemble``; on the
    CPU only, see :mod:`torchtrack.workers`).

    On the CPU, torch's own intra-op threads are set to 1 (a process-wide setting): on the
    tracker's small batches (hundreds of candidates) they cost more in barriers than they
    gain, and stall badly on a machine shared with other jobs (measured here: 0.4 against
    7 fps). With ``config.threads`` above 1 (0: one per core, up to 4), tiles of candidates
    are scored concurrently by a pool of that many threads instead. The default is 1: once the
    per-call overhead was cut, a pool of 2 was about 10% slower than none on this 2-core
    machine at load 4 (median fps of back-to-back runs, tools/track.py and bench_track.py).
    """
    config = config or TrackerConfig()
    if config.ensemble > 1:
        from .ensemble import EnsembleTracker

        members = [config.replace(seed=config.seed + m, ensemble=1)
                   for m in range(config.ensemble)]
        workers = config.workers or min(config.ensemble, usable_cores())
        if torch.device(config.device).type != "cpu":
            workers = 1
        executor = scoring_executor(config)         # one pool for the members in this process
        return EnsembleTracker([single_tracker(c, executor) for c in members],
                               workers=min(workers, config.ensemble))
    return single_tracker(config, scoring_executor(config))


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the system tells it, as
    under ``taskset``; else all of them)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def single_tracker(config: TrackerConfig, executor: Executor | None = None) -> Tracker:
    """One :class:`Tracker` for ``config`` (its ``ensemble`` ignored) scoring in ``executor``
    (None: in the calling thread), torch's intra-op threads set as :func:`build_tracker`
    says."""
    if torch.device(config.device).type == "cpu":
        torch.set_num_threads(1)
    return Tracker(config, SkeletonFK(), HistogramBhattacharyya(), executor)


def scoring_executor(config: TrackerConfig) -> Executor | None:
    """The pool of ``config.threads`` scoring threads, or None for one (or off the CPU)."""
    if torch.device(config.device).type != "cpu":
        return None
    threads = config.threads or min(4, os.cpu_count() or 1)
    return ThreadPoolExecutor(threads, thread_name_prefix="torchtrack-score") if threads > 1 \
        else None
