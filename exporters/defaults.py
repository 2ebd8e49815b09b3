"""The exporters' defaults that are also config settings (``export.usd``), defined once (no imports).

The export functions take them as keyword defaults and the export stage's `Settings` as field
defaults; a module of its own so reading a config does not import pxr.
"""

BLENDSHAPE_WEIGHTS = "split"  # each signed shape as _pos/_neg shapes with weights in [0, 1] (DCC-safe)
UP_AXIS = "Y"  # the asset frame: Y up, face towards +Z (like glTF)
