"""State and helpers shared by the CLI modules."""

from __future__ import annotations

from dataclasses import dataclass

from rich.console import Console


@dataclass
class _State:
    debug: bool = False


state = _State()
console = Console(stderr=True)
