"""Capture stage: sources (synthetic, file, V4L2, DepthAI) that record Sessions."""
