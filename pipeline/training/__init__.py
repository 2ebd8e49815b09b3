"""GANHead training: the prepared cache read per step (`dataset`), the two objectives (`losses`),
the trainer with exact resume (`trainer`; its bench is `pipeline.benchmarks.train`), safetensors checkpoints
(`checkpoint`), loss curves (`curves`), a toy cache and tiny preset for tests (`toy_cache`), and
the recipe of the embedded checkpoint (``tools/recipe/recipe_embedded.sh``, outside the package).

It sits above `pipeline.model` and `pipeline.data` (it needs both). Importing this package loads
nothing heavy; import the modules you use.
"""
