"""Capture sources: one protocol (:class:`~hoicap.capture.sources.base.Source`) for files, V4L2 and DepthAI."""
