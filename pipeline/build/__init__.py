"""What the GANHead stages share that is not a stage: an avatar's fields, its codes files, its parts.

- `pipeline.build.fields`: a GANHead + codes (or the analytic template) → numpy callables (model frame);
- `pipeline.build.codes`: the per-avatar codes files (`write_codes` / `read_codes`: what ``ganhead
  sample`` and ``ganhead fit`` write and the ``read_codes`` stage reads) and their latent hash;
- `pipeline.build.parts`: the extracted surface split into skin, eyeballs, hair and clothing;
- `pipeline.build.scan_albedo`: a scan's colours projected onto a fitted avatar;
- `pipeline.build.textures`: writing the baked maps.

The avatar itself is composed only by the stage graph (`pipeline.stages`, `pipeline.runner`);
``ganhead build`` runs that graph on codes files.
"""

from __future__ import annotations

from pipeline.build.codes import AvatarCodes, find_codes, read_codes, write_codes

# no eager import of `pipeline.build.fields` (torch): the codes I/O is used by torch-free commands
__all__ = ["AvatarCodes", "find_codes", "read_codes", "write_codes"]
