from pathlib import Path

import pytest
import yaml

from torchtrack.config import TrackerConfig, load_config
from torchtrack.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def test_default_yaml_restates_the_defaults():
    data = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    assert data == TrackerConfig().to_dict()
    assert load_config(ROOT / "configs" / "default.yaml") == TrackerConfig()


def test_overrides_and_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("candidates: 64\nw_hist: 2\n")
    cfg = load_config(path, candidates=None, beam=3)
    assert (cfg.candidates, cfg.w_hist, cfg.beam) == (64, 2.0, 3)


@pytest.mark.parametrize("text, message", [
    ("candidatez: 5\n", "did you mean 'candidates'"),
    ("candidates: many\n", "candidates must be int"),
    ("candidates: 0\n", "at least 1"),
    ("eval_pixels: 999\n", "cannot exceed"),
    ("coarse_pixels: -1\n", "coarse_pixels must be 0"),
    ("torso_share: 0.0\n", "torso_share must be above 0"),
    ("leg_restart: 1.5\n", "leg_restart must be between"),
    ("w_edge: -0.1\n", "w_edge must be 0 \\(off\\) or more"),
    ("w_length_torso: -1\n", "w_length_torso must be 0 \\(off\\) or more"),
    ("w_length_ankles: -0.3\n", "w_length_ankles must be 0 \\(off\\) or more"),
    ("w_limits: -0.3\n", "w_limits must be 0 \\(off\\) or more"),
    ("w_facing: -1\n", "w_facing must be 0 \\(off\\) or more"),
    ("w_gait: -0.1\n", "w_gait must be 0 \\(off\\) or more"),
    ("w_girdle: -0.3\n", "w_girdle must be 0 \\(off\\) or more"),
    ("ensemble: 0\n", "ensemble must be 1 \\(one tracker\\) or more"),
    ("workers: -1\n", "workers must be 0 \\(one per CPU core\\) or more"),
    ("foreshortening_bias: 1.5\n", "foreshortening_bias must be between 0 \\(off\\) and 1"),
    ("turn_candidates: -1\n", "turn_candidates must be 0 \\(off\\) or more"),
    ("depth_candidates: -1\n", "depth_candidates must be 0 \\(off\\) or more"),
    ("depth_reach: 0.5\n", "depth_reach must be between 0 \\(off\\) and 0.5"),
    ("torso_depth: 1.5\n", "torso_depth must be between 0"),
    ("[1, 2\n", "not valid YAML"),
])
def test_bad_config_is_one_line_user_error(tmp_path, text, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(UserError, match=message) as info:
        load_config(path)
    assert "\n" not in str(info.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_config(tmp_path / "nope.yaml")


def test_every_shipped_config_loads():
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        assert isinstance(load_config(path), TrackerConfig), path
