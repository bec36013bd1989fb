"""Learned keypoints (`vital.models.policies.keypoints`): a spatial softmax reads where a detector fires,
and a policy configured with them refuses combinations it cannot honour."""

import pytest
import torch

from vital.models.policies.keypoints import KeypointHead, cell_grid
from vital.training.train import make_config


def test_grid_runs_from_minus_one_to_one_across_the_map():
    grid = cell_grid(3, 4)
    assert grid.shape == (12, 2)
    assert grid[0].tolist() == [-1.0, -1.0] and grid[-1].tolist() == [1.0, 1.0]  # (x, y) of top-left, bottom-right
    assert grid[3].tolist() == [1.0, -1.0]  # the top row's last cell


def test_a_sharp_detector_reports_the_cell_it_fires_in():
    """One channel lit in one cell: a detector reading that channel alone, made sharp, points at the
    cell; moving the light moves the keypoint by the cells' spacing."""
    head = KeypointHead(channels=2, keypoints=1)
    with torch.no_grad():
        head.detectors.weight.zero_()
        head.detectors.bias.zero_()
        head.detectors.weight[0, 1] = 1.0
        head.log_temperature.fill_(-5.0)  # a temperature of e^-5: near argmax
    maps = torch.zeros(2, 2, 5, 9)
    maps[0, 1, 1, 2] = 1.0  # row 1, column 2
    maps[1, 1, 4, 8] = 1.0  # the bottom-right corner
    points = head(maps)
    assert points.shape == (2, 1, 2)
    torch.testing.assert_close(points[0, 0], torch.tensor([-1.0 + 2 * 2 / 8, -1.0 + 2 * 1 / 4]), atol=1e-3, rtol=0)
    torch.testing.assert_close(points[1, 0], torch.tensor([1.0, 1.0]), atol=1e-3, rtol=0)
    uniform = head(torch.zeros(1, 2, 5, 9))  # nothing lit: the map's centre
    torch.testing.assert_close(uniform, torch.zeros(1, 1, 2), atol=1e-6, rtol=0)


def test_keypoints_train_their_detectors_and_temperature():
    head = KeypointHead(channels=3, keypoints=4)
    head(torch.randn(2, 3, 4, 6)).square().sum().backward()
    assert head.detectors.weight.grad.abs().sum() > 0 and head.log_temperature.grad is not None


@pytest.mark.parametrize("overrides,reason", [(["keypoints=-1"], "keypoints must be >= 0"),
                                              (["keypoints=8", "keypoint_layer=5"], "keypoint_layer one of 1-4"),
                                              (["keypoints=8", "cache_features=true", "finetune_layer4=true"],
                                               "not with finetune_layer4")])
def test_keypoint_settings_are_checked(overrides, reason):
    with pytest.raises(ValueError, match=reason):
        make_config("act", "cpu", "vision", overrides=overrides)
