"""Synthetic textured head scans with known FLAME-layout parameters (``ganhead data synth``).

Each scan is a watertight bust built from the embedded head model: identity β, an ARKit-unit
expression ψ with jaw and gaze, a small neck and root pose, analytic eyeballs, procedural
shoulders cut flat, hair as a volume attached to the head, and skin/lip/brow/stubble/freckle,
iris and hair colours, written per the dataset contract of `pipeline.data`.

Modules: `params` (sampling), `sdf` (head SDF, primitives, narrow-band lattice evaluation),
`hair` (hair families in the neck frame), `texture` (colours, UV baking), `scan` (marching
cubes, files), `dataset` (parallel generation, ``index.csv``; its bench is `pipeline.benchmarks.synth`), `noise`.

Example::

    from pipeline.data.synth import SynthSettings, synth_dataset
    from pipeline.model.head_model import load_head_model

    synth_dataset("data/synth", SynthSettings(identities=4, expressions=3, seed=0), load_head_model(), workers=2)
"""

from pipeline.data.synth.dataset import SynthReport, SynthSettings, synth_dataset
from pipeline.data.synth.params import HAIR_FAMILIES, ScanParams, sample_scan_params
from pipeline.data.synth.scan import DEFAULT_RESOLUTION, SynthScan, build_scan, write_scan

__all__ = [
    "DEFAULT_RESOLUTION",
    "HAIR_FAMILIES",
    "ScanParams",
    "SynthReport",
    "SynthScan",
    "SynthSettings",
    "build_scan",
    "sample_scan_params",
    "synth_dataset",
    "write_scan",
]
