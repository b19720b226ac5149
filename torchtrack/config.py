"""The tracker's configuration: every setting, its default, and loading from YAML.

The defaults live here (a frozen dataclass), so that the package works when installed
without the repository; ``configs/default.yaml`` restates them for users to copy and edit
(a test keeps the two equal). A YAML file overrides any subset; an unknown key is an error,
since it is most likely a typo.
"""
from __future__ import annotations

import dataclasses
import difflib
import os
from dataclasses import dataclass, fields
from pathlib import Path

import yaml

from .errors import UserError


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`torchtrack.tracker.Tracker`.

    Counts are per joint and frame; a 2D candidate is scored at both depth roots of eq. 3,
    so ``candidates`` 2D positions make ``2 * candidates`` scored poses.
    """
    candidates: int = 512           # 2D candidate positions per joint and frame
    root_candidates: int = 256      # candidates for the pelvis (translation and scale)
    torso_share: float = 0.4        # share of candidates for spine, neck, head, shoulders and hips (searched narrowly)
    beam: int = 2                   # hypotheses kept per level of a limb chain (shoulder->elbow->wrist)
    turn_candidates: int = 64       # turns of the body about its vertical axis tried per frame, shoulders and hips together (0: off)
    torso_depth: float = 0.7        # the chest's depth over its breadth: the torso's rectangles narrow as the body turns (0: off, flat)
    template_pixels: int = 384      # cardboard pixels stored per segment
    eval_pixels: int = 256          # of them, scored per candidate (a fixed random subset)
    coarse_pixels: int = 0          # of those, scored in the coarse passes before each joint's fine pass (0, or eval_pixels or more: all)
    fov_deg: float = 60.0           # horizontal field of view assumed without focal_px / calibration
    root_scale_search: float = 0.04  # relative range of the root's scale searched per frame (0: fixed, as the paper)
    depth_candidates: int = 48      # the root's depths tried again per frame, scored with the torso and head (0: off)
    depth_reach: float = 0.02       # largest nudge per frame of the root's predicted depth towards the camera where the shins and head could run on past their ends (a body drawn too small; 0: off)
    w_hist: float = 1.0             # weight of the colour-histogram Bhattacharyya coefficient
    w_layout: float = 1.0           # weight of the per-pixel colour agreement with the deformed template
    w_foreground: float = 0.5       # weight of the share of foreground pixels under the template
    see_through: float = 0.5        # an arm whose colours differ from the chest's (Bhattacharyya of their first-frame histograms below this) sees through the torso's rectangles where a pixel shows one of the arm's colours and none of the torso's: a bare forearm across the shirt (0: off)
    w_explain: float = 0.3          # weight of the foreground a limb's candidate covers where no placed segment lies, times its 2D length over the bone's: a limb folded onto its parent or lying on the torso explains little (0: off)
    w_edge: float = 0.2             # weight of the share of edge pairs along the template's long sides that cross its outline: inner point of the part's colours, outer not (0: off)
    hidden_score: float = 0.15      # match credited for a template's share that cannot be seen (hidden by a nearer part, claimed, outside the frame)
    w_motion: float = 0.3           # motion prior: distance from the prediction, in search radii
    w_length: float = 0.6           # prior on changes of a limb's 2D foreshortening between frames (elbows, wrists, knees)
    w_length_torso: float = 1.0     # the same prior for the torso's joints (spine, neck, head, shoulders, hips)
    w_length_ankles: float = 0.6    # the same prior for the ankles (0.3 for a subject walking side-on: the suite's walk 1.0 px better over nine seeds, the other clips within their noise)
    w_depth: float = 0.2            # continuity of each bone's depth between frames
    foreshortening_bias: float = 0.05  # the written 3D pose reads each bone's 2D foreshortening this much nearer 1 (ends found a few px off make bones look shorter; 0: off)
    w_limits: float = 0.3           # joint limits of the legs: a knee bends one way, a thigh swings back only so far (0: off)
    w_facing: float = 1.0           # facing prior of the body's turn: a body that keeps walking faces the way it goes (0: off)
    w_gait: float = 0.0             # gait prior of the limbs: while walking, the two legs swing against each other, and so do the arms (0: off)
    w_girdle: float = 0.3           # girdle prior: both hips keep their annotated line through the pelvis (one rigid bone) however the body turns (0: off)
    torso_stiffness: float = 4.0    # how strongly neck / shoulders / hips keep their torso pose
    leg_restart: float = 0.35       # unexplained share of the foreground below the pelvis that makes the legs be tried again from the annotated pose (0: never)
    arm_restart: float = 0.2        # the same for the arms, in the box they can reach beside the torso, searched wider about the rest pose (0: never)
    restart_every: int = 3          # frames between those checks (a lost limb stays lost for many frames)
    foreground: bool = True         # use a static-camera background model to weight pixels
    smooth: int = 5                 # centred moving-average window applied to the output (0: off)
    work_width: int = 960           # frames wider than this are tracked scaled down to it (the results stay in the video's pixels; 0: the video's own size)
    ensemble: int = 2               # trackers with seeds seed, seed+1, ... side by side, their outputs combined joint by joint, weighted by their match scores (1: one tracker; on the CPU the members run in `workers` processes at once, else K times the time)
    workers: int = 0                # processes the ensemble's members are stepped in, side by side (0: one per CPU core, up to ensemble; 1: all in this one; CPU only)
    seed: int = 0
    device: str = "cpu"
    threads: int = 1                # CPU threads scoring candidates (0: one per core, up to 4; 1 was faster on a busy 2-core machine)

    def replace(self, **changes) -> "TrackerConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def config_from_dict(data: dict, base: TrackerConfig | None = None, source: str = "config") -> TrackerConfig:
    """Override ``base`` (default: the defaults) with the keys of ``data``, checking names and types."""
    base = base or TrackerConfig()
    if data is None:
        return base
    if not isinstance(data, dict):
        raise UserError(f"{source} must be a mapping of setting: value")
    known = {f.name: f for f in fields(TrackerConfig)}
    changes = {}
    for key, value in data.items():
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UserError(f"{source}: unknown setting {key!r}{hint}")
        want = type(getattr(base, key))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, want) or (want is int and isinstance(value, bool)):
            raise UserError(f"{source}: {key} must be {want.__name__}, got {value!r}")
        changes[key] = value
    cfg = dataclasses.replace(base, **changes)
    _check(cfg, source)
    return cfg


def _check(cfg: TrackerConfig, source: str) -> None:
    for name in ("candidates", "root_candidates", "beam", "template_pixels", "eval_pixels",
                 "restart_every"):
        if getattr(cfg, name) < 1:
            raise UserError(f"{source}: {name} must be at least 1")
    if cfg.depth_candidates < 0:
        raise UserError(f"{source}: depth_candidates must be 0 (off) or more")
    if not 0.0 <= cfg.depth_reach < 0.5:
        raise UserError(f"{source}: depth_reach must be between 0 (off) and 0.5")
    if cfg.turn_candidates < 0:
        raise UserError(f"{source}: turn_candidates must be 0 (off) or more")
    if not 0 <= cfg.torso_depth <= 1:
        raise UserError(f"{source}: torso_depth must be between 0 (off) and 1 (a round torso)")
    if cfg.coarse_pixels < 0:
        raise UserError(f"{source}: coarse_pixels must be 0 (all eval_pixels) or more")
    if cfg.eval_pixels > cfg.template_pixels:
        raise UserError(f"{source}: eval_pixels ({cfg.eval_pixels}) cannot exceed template_pixels "
                        f"({cfg.template_pixels})")
    if not 1.0 < cfg.fov_deg < 170.0:
        raise UserError(f"{source}: fov_deg must be between 1 and 170 degrees")
    for name in ("leg_restart", "arm_restart", "see_through"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise UserError(f"{source}: {name} must be between 0 (never) and 1")
    if not 0.0 < cfg.torso_share <= 1.0:
        raise UserError(f"{source}: torso_share must be above 0 and at most 1")
    for name in ("w_hist", "w_layout", "w_foreground", "w_explain", "w_edge", "w_motion",
                 "w_length", "w_length_torso", "w_length_ankles", "w_depth", "w_limits",
                 "w_facing", "w_gait", "w_girdle", "torso_stiffness"):
        if getattr(cfg, name) < 0:
            raise UserError(f"{source}: {name} must be 0 (off) or more")
    if not 0.0 <= cfg.foreshortening_bias < 1.0:
        raise UserError(f"{source}: foreshortening_bias must be between 0 (off) and 1")
    if not 0.0 <= cfg.hidden_score <= 1.0:
        raise UserError(f"{source}: hidden_score must be between 0 and 1")
    if cfg.threads < 0:
        raise UserError(f"{source}: threads must be 0 (one per core) or more")
    if cfg.ensemble < 1:
        raise UserError(f"{source}: ensemble must be 1 (one tracker) or more")
    if cfg.workers < 0:
        raise UserError(f"{source}: workers must be 0 (one per CPU core) or more")
    if cfg.smooth < 0:
        raise UserError(f"{source}: smooth must be 0 (off) or a window length")
    if cfg.work_width != 0 and cfg.work_width < 64:
        raise UserError(f"{source}: work_width must be 0 (the video's size) or at least 64 "
                        f"pixels, got {cfg.work_width}")


def load_config(path: str | os.PathLike | None = None, **overrides) -> TrackerConfig:
    """Defaults, then the YAML file at ``path`` (if any), then ``overrides`` that are not None."""
    cfg = TrackerConfig()
    if path is not None:
        path = Path(path)
        if not path.exists():
            raise UserError(f"config file not found: {path}")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise UserError(f"{path} is not valid YAML{where}") from None
        cfg = config_from_dict(data or {}, cfg, source=str(path))
    return config_from_dict({k: v for k, v in overrides.items() if v is not None}, cfg,
                            source="options")
