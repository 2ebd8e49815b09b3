# ganhead batch job: the default runs on the embedded model with no downloads.
# Every key is documented in schemas/config.schema.json (generated from pipeline/config.py);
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
executor:
  kind: local
  workers: null     # null: one per core
