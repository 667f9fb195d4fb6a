"""The pieces of the classical mask tracker (:mod:`hoicap.reconstruct.masks.classical`).

``flow`` (the clip at work size, DIS flow), ``regions`` (mask morphology), ``colour`` (GrabCut, colour models,
the joint assignment), ``plane`` (the table plane from depth), ``plate`` (a static camera's background plate),
``state`` (the typed per-clip and per-instance state), ``propagate`` (the forward and backward sweeps),
``auto`` (automatic objects).
"""
