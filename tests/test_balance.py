"""Class weights of the segmentation loss: hand-worked values, normalisation, bad input."""

import numpy as np
import pytest
import torch

from uno_gym.perception.balance import class_frequencies, class_weights


def test_frequencies_count_labelled_pixels():
    seg = torch.tensor([[0, 0, 0, 1], [1, 2, 0, 0]])
    np.testing.assert_allclose(class_frequencies(seg, 4), [5 / 8, 2 / 8, 1 / 8, 0.0])


def test_median_frequency_weights_hand_worked():
    freq = np.array([0.5, 0.25, 0.25 * 0.8, 0.05])  # median of the present classes: (0.25 + 0.2) / 2
    med = 0.225
    raw = med / freq
    expected = raw / (freq * raw).sum()
    np.testing.assert_allclose(class_weights(freq, "median_freq"), expected)
    sq = np.sqrt(raw)
    np.testing.assert_allclose(class_weights(freq, "sqrt_median_freq"), sq / (freq * sq).sum())


def test_weights_favour_rare_classes_keep_loss_scale_and_skip_absent_ones():
    freq = np.array([0.7, 0.2, 0.1, 0.0])
    w = class_weights(freq)
    assert w[2] > w[1] > w[0] > 0 and w[3] == 0.0
    assert (freq * w).sum() == pytest.approx(1.0)


def test_cap_limits_the_largest_weight():
    freq = np.array([0.98, 0.01999, 0.00001])
    w = class_weights(freq, "median_freq", max_weight=5.0)
    assert w.max() / w[w > 0].min() == pytest.approx(5.0)


def test_none_weighting_is_uniform_over_present_classes():
    np.testing.assert_array_equal(class_weights(np.array([0.5, 0.5, 0.0]), "none"), [1.0, 1.0, 0.0])


def test_bad_inputs_name_the_choices():
    with pytest.raises(ValueError, match="sqrt_median_freq"):
        class_weights(np.array([0.5, 0.5]), "inverse")
    with pytest.raises(ValueError, match="non-negative"):
        class_weights(np.array([0.5, -0.1]))
    with pytest.raises(ValueError, match=r"within \[0, 2\]"):
        class_frequencies(torch.tensor([0, 3]), 3)
