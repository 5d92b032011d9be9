"""NoisyDataset: seeded, per-frame reproducible image noise over any dataset."""
import numpy as np
import pytest

from fgslam.data import Frame
from fgslam.data.noisy import NoisyDataset


class _Grey:
    """Three mid-grey 40x30 frames with GT poses."""

    camera = "the camera"

    def __len__(self):
        return 3

    def __getitem__(self, i):
        return Frame(i, i / 30.0, np.full((30, 40, 3), 0.5, np.float32), None, np.eye(4))


def test_noise_has_the_asked_sigma_and_keeps_everything_else():
    noisy = NoisyDataset(_Grey(), sigma=4 / 255, seed=3)
    frame = noisy[1]
    assert frame.image.dtype == np.float32 and frame.image.shape == (30, 40, 3)
    assert abs(float(np.std(frame.image - 0.5)) - 4 / 255) < 0.1 * 4 / 255
    assert abs(float(np.mean(frame.image - 0.5))) < 1e-3
    assert frame.index == 1 and frame.timestamp == pytest.approx(1 / 30) and np.array_equal(frame.pose, np.eye(4))
    assert noisy.camera == "the camera" and len(noisy) == 3


def test_noise_is_reproducible_per_frame_and_differs_between_frames_and_seeds():
    noisy = NoisyDataset(_Grey(), sigma=0.02, seed=0)
    later = [noisy[i].image for i in (2, 0, 1)]
    assert np.array_equal(noisy[0].image, later[1]) and np.array_equal(noisy[2].image, later[0])
    assert not np.array_equal(noisy[0].image, noisy[1].image)
    assert not np.array_equal(noisy[0].image, NoisyDataset(_Grey(), sigma=0.02, seed=1)[0].image)


def test_images_stay_in_range_and_zero_sigma_is_the_dataset():
    assert NoisyDataset(_Grey(), sigma=1.0)[0].image.min() >= 0.0
    assert NoisyDataset(_Grey(), sigma=1.0)[0].image.max() <= 1.0
    assert np.array_equal(NoisyDataset(_Grey(), sigma=0.0)[0].image, _Grey()[0].image)
    with pytest.raises(ValueError, match="sigma"):
        NoisyDataset(_Grey(), sigma=-1.0)
