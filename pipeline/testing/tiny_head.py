"""A tiny random FLAME-layout `HeadModel` for fast tests of the FLAME layer and loaders.

It lives in `pipeline.model.tiny_head` (the benches fall back on it); re-exported here for tests.
"""

from __future__ import annotations

from pipeline.model.tiny_head import JOINTS, tiny_head_model

__all__ = ["JOINTS", "tiny_head_model"]
