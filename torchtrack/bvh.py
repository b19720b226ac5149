"""BVH motion capture files: parsing, forward kinematics, and mapping rigs onto our 16 joints.

Convention (owned here):

* A BVH file is read as written: its own units (cm, inches, ...) and its own world axes
  (Y up in every file this project uses). Nothing is rescaled or re-oriented here;
  :mod:`torchtrack.synth` does that.
* A joint's local transform is ``T(p) @ R``, where ``p`` is its OFFSET, or, when the joint has
  position channels, the channel values (they *replace* the OFFSET, as the Bandai-Namco files
  need), and ``R`` is the product of its rotation channels in the order they are listed
  (``Zrotation Xrotation Yrotation`` gives ``R = Rz @ Rx @ Ry``), degrees.
  ``global[j] = global[parent] @ local[j]``.
* Joint positions come back as ``(F, J, 3)`` arrays, ``F`` frames, ``J`` joints in file order;
  End Sites are joints too, named ``<parent>_end``, with no channels.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import UserError
from .skeleton import JOINTS

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class BVH:
    """A parsed BVH file.

    Fields:
        names: ``(J,)`` joint names in file order (End Sites as ``<parent>_end``).
        parents: ``(J,)`` parent index of each joint, -1 for the root; parents precede children.
        offsets: ``(J, 3)`` OFFSET of each joint, file units.
        channels: per joint, the tuple of its channel names in file order.
        channel_index: per joint, the column of its first channel in ``motion`` (-1: none).
        motion: ``(F, C)`` channel values per frame.
        frame_time: seconds per frame.
        path: where it was read from (or ``"<string>"``).
    """
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    channel_index: tuple[int, ...]
    motion: np.ndarray
    frame_time: float
    path: str = "<string>"

    @property
    def frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.names.index(name)


def parse_bvh(text: str, path: str = "<string>") -> BVH:
    """Parse the text of a BVH file; a malformed file raises :class:`UserError` naming the line."""
    tokens: list[tuple[str, int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            tokens.append((tok, lineno))
    pos = 0

    def fail(msg: str, at: int | None = None) -> UserError:
        line = tokens[min(at if at is not None else pos, len(tokens) - 1)][1] if tokens else 0
        return UserError(f"{path}: line {line}: {msg} (not a valid BVH file?)")

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise fail("unexpected end of file")
        pos += 1
        return tokens[pos - 1][0]

    def number() -> float:
        tok = take()
        try:
            return float(tok)
        except ValueError:
            raise fail(f"expected a number, got {tok!r}", pos - 1) from None

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    if not tokens or take().upper() != "HIERARCHY":
        raise fail("the file must start with HIERARCHY", 0)
    stack: list[int] = []
    n_channels = 0
    channel_index: list[int] = []
    while True:
        tok = take()
        if tok in ("ROOT", "JOINT") or (tok == "End" and tokens[pos][0] == "Site"):
            if tok == "End":
                take()
                if not stack:
                    raise fail("End Site outside a joint", pos - 1)
                name = names[stack[-1]] + "_end"
            else:
                name = take()
                if tok == "ROOT" and stack:
                    raise fail("ROOT inside a joint", pos - 1)
                if tok == "JOINT" and not stack:
                    raise fail("JOINT outside ROOT", pos - 1)
            if take() != "{":
                raise fail("expected '{'", pos - 1)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            channel_index.append(-1)
            stack.append(len(names) - 1)
        elif tok == "OFFSET":
            if not stack:
                raise fail("OFFSET outside a joint", pos - 1)
            offsets[stack[-1]] = [number(), number(), number()]
        elif tok == "CHANNELS":
            if not stack:
                raise fail("CHANNELS outside a joint", pos - 1)
            count = int(number())
            chans = tuple(take() for _ in range(count))
            for c in chans:
                if c not in _CHANNEL_NAMES:
                    raise fail(f"unknown channel {c!r}", pos - 1)
            channels[stack[-1]] = chans
            channel_index[stack[-1]] = n_channels
            n_channels += count
        elif tok == "}":
            if not stack:
                raise fail("unbalanced '}'", pos - 1)
            stack.pop()
        elif tok.upper() == "MOTION":
            if stack:
                raise fail("MOTION before the hierarchy is closed", pos - 1)
            break
        else:
            raise fail(f"unexpected {tok!r} in HIERARCHY", pos - 1)
    if not names:
        raise fail("no ROOT in HIERARCHY")
    if take() != "Frames:":
        raise fail("expected 'Frames:'", pos - 1)
    n_frames = int(number())
    if take() != "Frame" or take() != "Time:":
        raise fail("expected 'Frame Time:'", pos - 1)
    frame_time = number()
    if not frame_time > 0:
        raise fail("Frame Time must be positive", pos - 1)
    rest = tokens[pos:]
    expected = n_frames * n_channels
    if len(rest) < expected:
        raise UserError(f"{path}: Frames says {n_frames} frames of {n_channels} channels, "
                        f"but the file holds only {len(rest)} values")
    try:
        motion = np.array([float(t) for t, _ in rest[:expected]], dtype=np.float64)
    except ValueError:
        raise UserError(f"{path}: the MOTION section holds a value that is not a number") from None
    return BVH(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64),
               tuple(channels), tuple(channel_index),
               motion.reshape(n_frames, n_channels), float(frame_time), str(path))


def load_bvh(path: str | os.PathLike) -> BVH:
    """Read and parse a BVH file; a missing or malformed file raises :class:`UserError`."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"BVH file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise UserError(f"cannot read {path}: {e.strerror}") from None
    return parse_bvh(text, str(path))


def _axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """``(F, 3, 3)`` rotations about one axis ('X', 'Y' or 'Z')."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, l = np.zeros_like(c), np.ones_like(c)
    if axis == "X":
        m = [[l, o, o], [o, c, -s], [o, s, c]]
    elif axis == "Y":
        m = [[c, o, s], [o, l, o], [-s, o, c]]
    else:
        m = [[c, -s, o], [s, c, o], [o, o, l]]
    return np.stack([np.stack(r, -1) for r in m], -2)


def local_transforms(bvh: BVH) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's local rotation ``(F, J, 3, 3)`` and translation ``(F, J, 3)`` per frame."""
    F, Jb = bvh.frames, len(bvh.names)
    rot = np.broadcast_to(np.eye(3), (F, Jb, 3, 3)).copy()
    trans = np.broadcast_to(bvh.offsets, (F, Jb, 3)).copy()
    for j, chans in enumerate(bvh.channels):
        if not chans:
            continue
        base = bvh.channel_index[j]
        pos_axes = [i for i, c in enumerate(chans) if c.endswith("position")]
        if pos_axes:  # position channels replace the OFFSET (Bandai-Namco files)
            for i in pos_axes:
                trans[:, j, "XYZ".index(chans[i][0])] = bvh.motion[:, base + i]
        for i, c in enumerate(chans):
            if c.endswith("rotation"):
                rot[:, j] = rot[:, j] @ _axis_rotation(c[0], np.radians(bvh.motion[:, base + i]))
    return rot, trans


def forward_kinematics(bvh: BVH) -> np.ndarray:
    """Global joint positions ``(F, J, 3)`` of every frame, file units and axes.

    Vectorised over frames; the only loop is over the joints of the tree (parents first).
    """
    rot, trans = local_transforms(bvh)
    g_rot = np.empty_like(rot)
    g_pos = np.empty_like(trans)
    for j, p in enumerate(bvh.parents):
        if p < 0:
            g_rot[:, j], g_pos[:, j] = rot[:, j], trans[:, j]
        else:
            g_pos[:, j] = g_pos[:, p] + np.einsum("fab,fb->fa", g_rot[:, p], trans[:, j])
            g_rot[:, j] = g_rot[:, p] @ rot[:, j]
    return g_pos


# --- rigs -------------------------------------------------------------------------------

# For each of our joints, the rig's joint whose position gives it (in the CMU rig, Spine1 and
# Neck coincide at the neck's base, so the chest is Spine). ``head`` is the rig's head
# joint (its base or centre): the head top is extrapolated along neck -> head by synth's
# retargeting, which uses only the direction of each bone.
RIGS: dict[str, dict[str, str]] = {
    "cmu31": {
        "pelvis": "Hips", "spine": "Spine", "neck": "Neck", "head": "Head",
        "r_shoulder": "RightArm", "r_elbow": "RightForeArm", "r_wrist": "RightHand",
        "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "l_wrist": "LeftHand",
        "r_hip": "RightUpLeg", "r_knee": "RightLeg", "r_ankle": "RightFoot",
        "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot",
    },
    "character_creator": {
        "pelvis": "CC_Base_Pelvis", "spine": "CC_Base_Spine02", "neck": "CC_Base_NeckTwist01",
        "head": "CC_Base_Head",
        "r_shoulder": "CC_Base_R_Upperarm", "r_elbow": "CC_Base_R_Forearm",
        "r_wrist": "CC_Base_R_Hand",
        "l_shoulder": "CC_Base_L_Upperarm", "l_elbow": "CC_Base_L_Forearm",
        "l_wrist": "CC_Base_L_Hand",
        "r_hip": "CC_Base_R_Thigh", "r_knee": "CC_Base_R_Calf", "r_ankle": "CC_Base_R_Foot",
        "l_hip": "CC_Base_L_Thigh", "l_knee": "CC_Base_L_Calf", "l_ankle": "CC_Base_L_Foot",
    },
    "bandai22": {
        "pelvis": "Hips", "spine": "Chest", "neck": "Neck", "head": "Head",
        "r_shoulder": "UpperArm_R", "r_elbow": "LowerArm_R", "r_wrist": "Hand_R",
        "l_shoulder": "UpperArm_L", "l_elbow": "LowerArm_L", "l_wrist": "Hand_L",
        "r_hip": "UpperLeg_R", "r_knee": "LowerLeg_R", "r_ankle": "Foot_R",
        "l_hip": "UpperLeg_L", "l_knee": "LowerLeg_L", "l_ankle": "Foot_L",
    },
}


def detect_rig(bvh: BVH) -> str:
    """The name of the rig in :data:`RIGS` whose joints the file has all of.

    Raises :class:`UserError` naming the closest rig and the joints it lacks.
    """
    have = set(bvh.names)
    best, best_missing = None, None
    for rig, table in RIGS.items():
        missing = [n for n in table.values() if n not in have]
        if not missing:
            return rig
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = rig, missing
    raise UserError(
        f"{bvh.path}: unknown rig (joints {', '.join(bvh.names[:4])}, ...): known rigs are "
        f"{', '.join(RIGS)}; closest is {best}, which lacks {', '.join(best_missing[:4])}")


def rig_joints(bvh: BVH, rig: str | None = None) -> np.ndarray:
    """Positions ``(F, 16, 3)`` of the rig joints that stand for our 16 joints (JOINTS order),
    file units and axes. ``rig=None`` detects it; an unknown name raises :class:`UserError`."""
    if rig is None:
        rig = detect_rig(bvh)
    if rig not in RIGS:
        raise UserError(f"unknown rig {rig!r}: choose one of {', '.join(RIGS)}")
    table = RIGS[rig]
    missing = [table[j] for j in JOINTS if table[j] not in bvh.names]
    if missing:
        raise UserError(f"{bvh.path}: not a {rig} rig, it lacks {', '.join(missing[:4])}")
    idx = [bvh.index(table[j]) for j in JOINTS]
    return forward_kinematics(bvh)[:, idx]
