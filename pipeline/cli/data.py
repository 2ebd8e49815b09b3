"""``ganhead data ...``: synthetic scans, real-scan ingest, FLAME-layout fitting, preprocessing.

The commands live in `pipeline.cli.data_synth` (synth, sheet, fit-flame) and
`pipeline.cli.data_prepare` (prepare); each module adds its commands through ``register(app)``.
"""

from __future__ import annotations

import typer

from pipeline.cli import data_prepare, data_synth

app = typer.Typer(
    help="Training data: synthetic scans, ingest, FLAME-layout fitting, preprocessing.", no_args_is_help=True
)
data_synth.register(app)
data_prepare.register(app)
