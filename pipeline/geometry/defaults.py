"""The geometry functions' defaults that are also config settings, defined once (no imports).

The geometry functions take them as keyword defaults and the stages' `Settings` (the config's
``extract`` and ``bake`` sections) take them as field defaults, so a default changes in one place.
Kept in a module of its own because the functions' modules pull in scipy and scikit-image, which
reading a config should not.
"""

EXTRACT_MARGIN = 1.1  # extraction cube side / the canonical FLAME's largest extent (docs/model.md §6.1)
MISE_NEAR = 0.5  # logit units: MISE also refines cells with a corner this close to the level
MISE_DILATION = 1  # cells: MISE dilates the active cells by this much per level
MIN_PART_FRACTION = 0.005  # extra components (eyes) are kept when their area is ≥ this × the head's
BAKE_PADDING = 4  # texels: bakes are dilated this far past the charts' edges
