import numpy as np
import pytest

from torchtrack.errors import UserError
from torchtrack.results import ResultsWriter, header, read_results


def test_headers_follow_interface():
    assert header("joints2d")[:5] == ["frame", "pelvis_u", "pelvis_v", "spine_u", "spine_v"]
    assert len(header("joints3d")) == 1 + 48 and header("joints3d")[-1] == "l_ankle_z"
    assert header("angles")[1:4] == ["spine_z", "spine_y", "spine_x"] and len(header("angles")) == 46
    assert header("scores") == ["frame", "pelvis", "spine", "neck", "head", "r_shoulder",
                                "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist",
                                "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle"]


def test_round_trip_with_lost_values_and_resume(tmp_path):
    rng = np.random.default_rng(0)
    rows = [(rng.normal(size=(16, 2)) * 100, rng.normal(size=(16, 3)), rng.normal(size=(15, 3)),
             rng.uniform(size=16)) for _ in range(3)]
    rows[1][0][5] = np.nan
    with ResultsWriter(tmp_path) as w:
        for i in range(2):
            w.write(i, *rows[i])
    with ResultsWriter(tmp_path, resume=True) as w:
        w.write(2, *rows[2])
    res = read_results(tmp_path)
    assert res.frames.tolist() == [0, 1, 2]
    want = np.stack([r[0] for r in rows])
    np.testing.assert_allclose(res.joints2d, want, rtol=1e-5, equal_nan=True)
    assert np.isnan(res.joints2d[1, 5]).all()
    np.testing.assert_allclose(res.angles_deg, np.stack([r[2] for r in rows]), rtol=1e-5)


def test_missing_folder_is_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        read_results(tmp_path / "nope")
