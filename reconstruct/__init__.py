"""Reconstruct stage: Session -> camera poses, depth, masks, per-frame world points (Scan)."""
