"""Condition stage: Scan points -> HVG-3D condition clips."""
