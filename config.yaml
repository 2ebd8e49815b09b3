# ganhead batch job: the default runs on the embedded model with no downloads.
# Every key is documented in docs/config.md and schemas/config.schema.json (both generated from
# the stages' Settings and pipeline/config.py: `ganhead config docs`, `ganhead config schema`);
# `ganhead config check config.yaml` prints the effective settings.
# yaml-language-server: $schema=schemas/config.schema.json
batch:
  count: 8          # avatars in the crowd
  seed: 0           # batch seed; avatar i gets a seed derived from (seed, i)
  id_prefix: avatar
model:
  head_model: null  # null: $FLAME_MODEL_PATH, then the embedded MakeHuman-based head
  checkpoint: null  # null: the embedded GANHead checkpoint
source:
  # `sample`: GANHead avatars from the embedded checkpoint (sample → extract → lod → unwrap → bake →
  # rig), each with its own shape, hair and colour codes drawn with a per-avatar seed.
  # `fit` fits GANHead to the scans listed under source.scans. `head` makes the crowd from the
  # embedded FLAME-layout head model alone (a random identity β and skin tone per avatar, no hair);
  # there lod0 is the head model's own mesh (8,792 triangles), each smaller lod.faces budget adds a
  # LOD, bake.texture_sizes[0] sizes the lod0/lod1 textures (halved after) and extract is unused.
  mode: sample      # sample | fit | head
  truncation: 0.7
extract:
  resolution: 256
  mise_start: 32
lod:
  faces: [30000, 10000, 3000, 800]
bake:
  texture_sizes: [2048, 1024, 512, 256]
  format: png8
  padding: 4
export:
  usd:
    format: usdc
    blendshape_weights: split
  gltf: true
preview:
  enabled: true
  size: 256
validate:
  suite: null       # rule keywords as for `ganhead validate --suite`; null: every rule
  usd_checks: true  # also OpenUSD's own validators
stages:
  extra: []         # plug-in stages (entry points in group ganhead.stages) to add to the graph
  settings: {}      # their settings, by stage name
executor:
  kind: local
  workers: null     # null: one per core
  ray_address: null # kind ray: null starts Ray on this machine; or auto / ray://host:10001
