"""Stateless metric functions (torch; they run on the tensors' device) and the feature networks."""

from hoicap.evaluate.metrics.frechet import FeatureStats, frechet_distance
from hoicap.evaluate.metrics.pixel import l1, mse, psnr, ssim
from hoicap.evaluate.metrics.temporal import gmsd_t, gmsd_t_frames, ssim_and_st_ssim, st_ssim

__all__ = ["FeatureStats", "frechet_distance", "l1", "mse", "psnr", "ssim", "gmsd_t", "gmsd_t_frames",
           "ssim_and_st_ssim", "st_ssim"]
