"""The in-loop diagnosis helpers and the loop-calibration job's guards."""

from __future__ import annotations

import numpy as np
import pytest

from uno_gym.agents.inspect.diagnose import _mode_downsample, misreads, render
from uno_gym.cli import main
from uno_gym.perception.metrics import iou_per_class as iou  # the one IoU the diagnosis uses


def test_misreads_are_the_largest_off_diagonal_shares():
    conf = np.array([[8, 2, 0], [0, 5, 5], [0, 0, 10]])  # class b is read as c half the time
    top = misreads(conf, ("a", "b", "c"), top=2)
    assert top[0] == ("b", "c", 0.5) and top[1] == ("a", "b", 0.2)


def test_iou_per_class():
    conf = np.array([[3, 1], [1, 5]])
    np.testing.assert_allclose(iou(conf), [3 / 5, 5 / 7])
    assert np.isnan(iou(np.array([[0, 0], [0, 4]]))[0])


def test_mode_downsample_follows_the_wrapper():
    seg = np.zeros((4, 4), np.int64)
    seg[:2, :2] = 2  # a whole 2x2 window of class 2
    seg[2, 2] = 1  # one pixel of class 1 among three of class 0
    out = _mode_downsample(seg, 2, 3)
    np.testing.assert_array_equal(out, [[2, 0], [0, 0]])


def test_render_lists_every_row():
    report = {"env_id": "uno_gym/Drive-v0", "seeds": [1000, 1001], "rows": [
        {"condition": "blackout", "front_end": "uno++", "episodes": 2, "successes": 1, "offroad": 1, "collisions": 0,
         "mean_deviation": {"rgb": 0.45, "depth": 0.9}, "misreads": [("vehicle", "road", 0.6)]}]}
    md = render(report)
    assert "| blackout | uno++ | 1/2 | 1 | 0 | rgb 0.45, depth 0.90 | vehicle → road 0.60 |" in md


@pytest.mark.parametrize("argv, match", [
    (["calibrate", "loop", "uno_gym/Drive-v0", "--seeds", "1000-1010", "--data", ".", "--out", "."],
     "policy_validation block"),
    (["inspect", "diagnose", "uno_gym/Drive-v0", "--seeds", "100000-100002", "--data", "."], "development_study block"),
])
def test_seed_blocks_are_enforced(argv, match, capsys):
    assert main(argv) == 2
    assert match in capsys.readouterr().err
