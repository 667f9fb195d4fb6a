"""Generate stage: the point-cloud-ControlNet image-to-video generator."""
