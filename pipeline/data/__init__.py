"""Training data: scan ingest (`scans`), inside labels (`occupancy`), preprocessing (`prepare`).

The dataset contract every part keeps (synthetic scans, ingest, FLAME-layout fitting, prepare):
``DIR/index.csv`` (``id,identity,expression,hair_family``) and one folder per scan,
``DIR/<id>/<id>.obj`` (+ ``.mtl`` + texture) or ``.ply`` or ``.glb``, optionally with
``DIR/<id>/<id>_flame.npz`` holding ``betas`` (100,), ``expression`` (50,), ``pose`` (15,),
``scale`` () and ``transl`` (3,) such that ``p_scan ≈ scale · v(β, ψ, θ) + transl``.
The modules are imported on use; importing this package loads nothing heavy.
"""
