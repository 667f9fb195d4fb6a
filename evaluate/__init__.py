"""Evaluate stage: TACO-style video metrics, full frame and masked region."""
