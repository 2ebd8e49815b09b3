"""How new avatars' codes are drawn, by name (torch-free, so settings models can name them).

`pipeline.model.sampling` implements the samplers; the ``sample`` stage's Settings
(``source.sampler``, ``source.truncation``), ``ganhead sample`` and ``ganhead eval generate`` take
their defaults from here.
"""

from __future__ import annotations

from typing import Literal, get_args

Sampler = Literal["mixture", "gaussian"]
SAMPLERS: tuple[str, ...] = get_args(Sampler)
DEFAULT_SAMPLER: Sampler = "mixture"
DEFAULT_TRUNCATION = 0.7  # t of `ganhead run`, `ganhead sample` and `ganhead eval generate`
