"""BVH parsing, forward kinematics and rig mapping (torchtrack/bvh.py)."""
from __future__ import annotations

import numpy as np
import pytest

from torchtrack.bvh import RIGS, detect_rig, forward_kinematics, load_bvh, parse_bvh, rig_joints
from torchtrack.errors import UserError
from torchtrack.skeleton import JOINT_INDEX
from torchtrack.synth import DEMO_BVH

# A root with its position channels in an unusual order, a child turned about z, a joint whose
# channels list Y before X, and End Sites.
SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 9 9 9
  CHANNELS 6 Zposition Xposition Yposition Yrotation Xrotation Zrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Arm
    {
      OFFSET 5 0 0
      CHANNELS 2 Yrotation Xrotation
      End Site
      {
        OFFSET 0 0 3
      }
    }
  }
  JOINT Leg
  {
    OFFSET 0 -4 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -2 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
3 1 2  0 0 0   90 0 0   0 0   0 -4 0  0 0 0
0 0 0  90 0 0  0 0 0    90 90   7 -1 0  0 0 90
"""


def test_parse_small():
    b = parse_bvh(SMALL)
    assert b.names == ("Hips", "Chest", "Arm", "Arm_end", "Leg", "Leg_end")
    assert b.parents == (-1, 0, 1, 2, 0, 4)
    assert b.frames == 2 and b.frame_time == pytest.approx(0.04) and b.fps == pytest.approx(25)
    assert b.channels[2] == ("Yrotation", "Xrotation")
    assert b.channel_index == (0, 6, 9, -1, 11, -1)
    assert b.motion.shape == (2, 17)


def test_fk_by_hand():
    p = forward_kinematics(parse_bvh(SMALL))
    # Frame 0: root at (x, y, z) = (1, 2, 3) (channels Z X Y), no root rotation; the chest
    # turned 90 deg about z, so the arm's +x offset points along +y.
    f0 = {"Hips": (1, 2, 3), "Chest": (1, 12, 3), "Arm": (1, 17, 3), "Arm_end": (1, 17, 6),
          "Leg": (1, -2, 3), "Leg_end": (1, -4, 3)}
    # Frame 1: the root turned 90 deg about y (x -> -z, z -> x); the arm turned y 90 then
    # x 90: its end site offset (0, 0, 3) -> Rx: (0, -3, 0) -> Ry: (0, -3, 0) -> root Ry: same.
    # The leg's position channels (7, -1, 0) replace its OFFSET and are rotated by the root:
    # (7, -1, 0) -> (0, -1, -7); its own Yrotation 90 turns the end site's (0, -2, 0): no change.
    f1 = {"Hips": (0, 0, 0), "Chest": (0, 10, 0), "Arm": (0, 10, -5), "Arm_end": (0, 7, -5),
          "Leg": (0, -1, -7), "Leg_end": (0, -3, -7)}
    names = parse_bvh(SMALL).names
    for frame, want in ((0, f0), (1, f1)):
        for n, xyz in want.items():
            np.testing.assert_allclose(p[frame, names.index(n)], xyz, atol=1e-9,
                                       err_msg=f"frame {frame} joint {n}")


def _one_joint(channels: str) -> str:
    return f"""HIERARCHY
ROOT A
{{
  OFFSET 0 0 0
  CHANNELS 2 {channels}
  End Site
  {{
    OFFSET 0 0 1
  }}
}}
MOTION
Frames: 1
Frame Time: 0.1
90 90
"""


def test_rotation_order_matters():
    # "Zrotation Xrotation": R = Rz @ Rx, so (0, 0, 1) -> Rx(90): (0, -1, 0) -> Rz(90): (1, 0, 0).
    b = parse_bvh(_one_joint("Zrotation Xrotation"))
    np.testing.assert_allclose(forward_kinematics(b)[0, 1], (1, 0, 0), atol=1e-12)
    # "Xrotation Zrotation": R = Rx @ Rz, so (0, 0, 1) -> Rz: unchanged -> Rx(90): (0, -1, 0).
    b = parse_bvh(_one_joint("Xrotation Zrotation"))
    np.testing.assert_allclose(forward_kinematics(b)[0, 1], (0, -1, 0), atol=1e-12)


@pytest.mark.parametrize("text, words", [
    ("", "HIERARCHY"),
    ("HIERARCHY\nROOT A\n{\nOFFSET 0 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n0", "number"),
    (SMALL.replace("Frames: 2", "Frames: 3"), "3 frames"),
    (SMALL.replace("Xrotation Zrotation", "Xrotation Wrotation"), "Wrotation"),
    (SMALL.replace("Frame Time: 0.04", "Frame Time: 0"), "positive"),
])
def test_malformed(text, words):
    with pytest.raises(UserError, match=words):
        parse_bvh(text)


def test_missing_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_bvh(tmp_path / "none.bvh")


def test_unknown_rig():
    b = parse_bvh(SMALL, "small.bvh")
    with pytest.raises(UserError, match="unknown rig"):
        detect_rig(b)
    with pytest.raises(UserError, match="unknown rig 'nope'"):
        rig_joints(b, "nope")
    with pytest.raises(UserError, match="not a bandai22 rig"):
        rig_joints(b, "bandai22")


def test_shipped_clip():
    b = load_bvh(DEMO_BVH)
    assert b.frames == 300 and b.fps == pytest.approx(30, rel=1e-5)
    assert detect_rig(b) == "cmu31"
    assert np.isfinite(rig_joints(b)).all()


SHARED_FILES = {  # file: (frames, frame time, rig, toe joint of the left foot)
    "cmu/01_01_jumps.bvh": (2752, 1 / 120, "cmu31", "LeftToeBase"),
    "cmu/02_01_walk.bvh": (171, 1 / 60, "character_creator", "CC_Base_L_ToeBase"),
    "cmu/05_02_dance.bvh": (562, 1 / 60, "character_creator", "CC_Base_L_ToeBase"),
    "bandai/dataset-1_kick_normal_001.bvh": (358, 1 / 30, "bandai22", "Toes_L"),
    "bandai/dataset-1_walk_normal_001.bvh": (195, 1 / 30, "bandai22", "Toes_L"),
    "bandai/dataset-2_raise-up-left-hand_normal_001.bvh": (55, 1 / 30, "bandai22", "Toes_L"),
    "bandai/dataset-2_walk-turn-left_normal_001.bvh": (102, 1 / 30, "bandai22", "Toes_L"),
    "bandai/dataset-2_wave-right-hand_normal_001.bvh": (187, 1 / 30, "bandai22", "Toes_L"),
}


@pytest.mark.parametrize("name", sorted(SHARED_FILES))
def test_shared_files(shared, name):
    frames, frame_time, rig, toe = SHARED_FILES[name]
    b = load_bvh(shared / "data" / "mocap" / name)
    assert b.frames == frames
    assert b.frame_time == pytest.approx(frame_time, rel=1e-3)
    assert detect_rig(b) == rig
    j = rig_joints(b)[1:]  # frame 0 of 01_01 is a T-pose
    assert j.shape == (frames - 1, 16, 3) and np.isfinite(j).all()
    J = JOINT_INDEX
    y = j[..., 1].mean(0)  # Y up in every file
    assert y[J["head"]] > y[J["neck"]] > y[J["spine"]] > y[J["pelvis"]]
    for s in "lr":
        assert y[J[f"{s}_hip"]] > y[J[f"{s}_knee"]] > y[J[f"{s}_ankle"]]
    # Left is the subject's left: with forward from ankle to toe (frames where the foot is
    # flat, not on tiptoe) and Y up, left = up x forward.
    p = forward_kinematics(b)[1:]
    fwd = p[:, b.index(toe)] - p[:, b.index(RIGS[rig]["l_ankle"])]
    flat = np.abs(fwd[:, 1]) < 0.85 * np.linalg.norm(fwd, axis=-1)
    assert flat.sum() > 10
    left = np.cross([0.0, 1.0, 0.0], fwd[flat])
    hips = (j[:, J["l_hip"]] - j[:, J["r_hip"]])[flat]
    assert np.median((hips * left).sum(-1)) > 0
