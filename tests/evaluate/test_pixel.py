import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from hoicap.errors import InputError
from hoicap.evaluate.metrics.pixel import PSNR_MAX_DB, l1, psnr, ssim


def _t(v: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(v).permute(0, 3, 1, 2).float()


@pytest.mark.parametrize("shape", [(3, 48, 64, 3), (2, 33, 45, 3), (2, 480, 720, 3)])
def test_psnr_ssim_match_skimage(shape):
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 256, shape, dtype=np.uint8)
    pred = np.clip(gt + rng.normal(0, 25, shape), 0, 255).astype(np.uint8)
    ours_p = psnr(_t(pred), _t(gt)).numpy()
    ours_s = ssim(_t(pred), _t(gt)).numpy()
    for i in range(shape[0]):
        ref_p = peak_signal_noise_ratio(gt[i], pred[i], data_range=255)
        ref_s = structural_similarity(gt[i], pred[i], gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                      data_range=255, channel_axis=-1)
        assert ours_p[i] == pytest.approx(ref_p, abs=1e-9)
        assert ours_s[i] == pytest.approx(ref_s, abs=1e-5)


def test_ssim_is_mean_over_channels_of_per_channel_ssim():
    rng = np.random.default_rng(3)
    gt = rng.integers(0, 256, (1, 40, 40, 3), dtype=np.uint8)
    pred = gt.copy()
    pred[..., 1] = np.clip(pred[..., 1] + rng.normal(0, 40, pred.shape[:3]), 0, 255).astype(np.uint8)[0]
    per_channel = [structural_similarity(gt[0, ..., c], pred[0, ..., c], gaussian_weights=True, sigma=1.5,
                                         use_sample_covariance=False, data_range=255) for c in range(3)]
    assert per_channel[0] == pytest.approx(1.0) and per_channel[1] < 0.9
    assert float(ssim(_t(pred), _t(gt))[0]) == pytest.approx(np.mean(per_channel), abs=1e-5)


def test_l1_and_masked_normalisation():
    gt = np.zeros((2, 8, 8, 3), np.uint8)
    pred = gt.copy()
    pred[:, :4] = 10  # top half off by 10
    assert l1(_t(pred), _t(gt)).tolist() == [5.0, 5.0]
    mask = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    mask[0, :, :4] = True  # frame 0: region = the wrong half; frame 1: empty
    out = l1(_t(pred) * mask, _t(gt) * mask, mask)
    assert out[0] == 10.0 and torch.isnan(out[1])
    # PSNR over the masked pixels: MSE = 100 -> 20 log10(255 / 10)
    assert float(psnr(_t(pred) * mask, _t(gt) * mask, mask)[0]) == pytest.approx(20 * np.log10(25.5))


def test_psnr_identical_frames_is_capped():
    v = np.full((2, 16, 16, 3), 7, np.uint8)
    assert psnr(_t(v), _t(v)).tolist() == [PSNR_MAX_DB, PSNR_MAX_DB]


def test_shape_errors():
    with pytest.raises(InputError, match="shapes differ"):
        psnr(torch.zeros(2, 3, 8, 8), torch.zeros(3, 3, 8, 8))
    with pytest.raises(InputError, match="too small"):
        ssim(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8))
    with pytest.raises(InputError, match="mask"):
        l1(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8), torch.ones(1, 3, 8, 8, dtype=torch.bool))
