"""The on-disk formats: Session (capture), Scan (reconstruction), ConditionClip (HVG-3D condition)."""
