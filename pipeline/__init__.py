"""The pipeline: chains the stages (capture -> reconstruct -> condition -> report) into one run.

The one layer that may import every stage (stages never import it; ``tests/spine/test_layering.py``).
:func:`~hoicap.pipeline.scan.run_scan` is what ``hoicap scan`` runs (:mod:`hoicap.pipeline.cli`);
:func:`~hoicap.pipeline.scan.scan_item` runs one input of a batch (its summary, the seconds per stage and its
error as one line instead of raising); :mod:`hoicap.pipeline.summary` is what a scan prints.
"""
