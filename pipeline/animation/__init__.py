"""FLAME animation: sequences (θ, ψ, fps), ARKit-52 CSV import and a procedural demo.

- `pipeline.animation.sequence`: `FlameSequence`, `load_sequence` (.npz / .json).
- `pipeline.animation.arkit_csv`: ARKit weight CSVs (Live Link Face and similar) → FlameSequence.
- `pipeline.animation.demo`: a short procedural sequence (speech-like jaw, head turn, blink, smile).

numpy/scipy only; the SkelAnimation writer lives in `exporters.usd.anim`.
"""
