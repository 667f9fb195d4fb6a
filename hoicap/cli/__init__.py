"""The ``hoicap`` command line: :mod:`~hoicap.cli.main` (the entry point, one-line errors, mounting every
stage's commands and the pipeline's ``hoicap scan``), :mod:`~hoicap.cli.env` (``hoicap env``: collects each
stage's ``probes()``), :mod:`~hoicap.cli.options` (options mapped onto config dataclasses, defaults written
once). The one part of the spine that imports the stages."""
