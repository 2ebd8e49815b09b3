"""The one stderr console: the CLI prints to it and progress bars draw on it, so they interleave.

Below every package (`pipeline.cli._common` re-exports it), so `pipeline.data` can draw its
progress bars on it without importing the CLI.
"""

from __future__ import annotations

from rich.console import Console

console = Console(stderr=True)
