"""State and helpers shared by the CLI modules."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.console import console

__all__ = ["console", "state"]


@dataclass
class _State:
    debug: bool = False


state = _State()
