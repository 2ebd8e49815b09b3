"""Build assets from model fields without the batch runner: `build_avatar`, `build_from_fields`.

- `pipeline.build.fields`: a GANHead + codes (or the analytic template) → numpy callables;
- `pipeline.build.avatar`: the steps extract → lod → fields → rig → unwrap → bake → `AvatarAsset`;
- `pipeline.build.codes`: the per-avatar codes files ``ganhead sample`` writes;
- `pipeline.build.textures`: writing the baked maps.
"""

from __future__ import annotations

from pipeline.build.avatar import BuildSettings, build_avatar, build_from_fields, build_settings
from pipeline.build.codes import AvatarCodes, find_codes, read_codes
from pipeline.build.fields import AvatarFields, ganhead_fields, template_fields

__all__ = [
    "AvatarCodes",
    "AvatarFields",
    "BuildSettings",
    "build_avatar",
    "build_from_fields",
    "build_settings",
    "find_codes",
    "ganhead_fields",
    "read_codes",
    "template_fields",
]
