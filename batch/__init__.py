"""Batch work over many inputs on Ray: ``hoicap batch scan`` (a results table, resumable) and ``hoicap batch
dataset`` (the clips gathered into a training set with splits by item). Ray is an optional extra
(``pip install 'hoicap[batch]'``); see docs/batch.md."""
