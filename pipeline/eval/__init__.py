"""Quality evaluation of the model: the paper's scan-fitting table and generation metrics.

- `pipeline.eval.fit_eval`: ``ganhead eval fit``: fit the FLAME-layout head model alone and GANHead
  to each scan, compare each fit with the scan (`pipeline.geometry.metrics`), write
  ``report.json``, ``table.md``, a picture and the fitted surfaces per scan.
- `pipeline.eval.generate_eval`: ``ganhead eval generate``: diversity of samples, coverage of a
  held-out set, and animation checks (the jaw opens the mouth; expressions move the face, not the hair).

This package sits above `pipeline.model` and `pipeline.data` (it needs both), like `pipeline.training`.
"""
