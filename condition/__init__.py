"""Condition stage: Scan points -> HVG-3D condition clips.

``build.py`` builds the clips (``build_clips``), ``config.py`` holds ``ConditionConfig``, ``cli.py`` is
``hoicap condition`` and the condition options ``hoicap scan`` shares (:mod:`hoicap.pipeline.cli`).
"""
