"""Count the places each config setting is defined (issue #13: one definition per setting).

For every key of ``config.yaml`` (walked from `pipeline.config.Config` at run time) it lists:

- ``defs``: pydantic field declarations that write the setting's default, constraints or
  description themselves (``x: int = Field(4, ge=0, ...)`` or a bare literal default), in the
  config model or in the Settings of a stage that reads the key's section;
- ``refs``: declarations that copy another model's field instead (``config_field(...)``,
  ``shared_field(...)``), or required fields without a default that the runner fills from the
  config: the same definition reached from a second model;
- ``sig``: function parameters anywhere under ``pipeline/`` and ``exporters/`` with the key's name
  (or its stage alias) and the same literal default: a default written again below the config;
- ``cli``: ``typer.Option`` calls of ``pipeline/cli/`` whose option has the key's name (``--steps``,
  ``--fit-points``) and the same literal, non-zero default: a default written again above it.

Run it from the repository root (``PYTHONPATH=$PWD python tools/setting_definitions.py``); it
prints one row per key and the totals. It only reads: source files through `ast`, the models
through their fields.
"""

from __future__ import annotations

import ast
import inspect
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from pydantic import BaseModel

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_CALLS = {"config_field", "shared_field"}
# the sections each built-in stage reads, and the names its Settings give a config key
STAGE_SECTIONS = {
    "head": ("lod", "bake"),
    "sample": ("source", "batch"),
    "fit": ("fit",),
    "extract": ("extract",),
    "lod": ("lod",),
    "unwrap": ("bake",),
    "bake": ("bake",),
    "export": ("export",),
    "validate": ("validate",),
    "preview": ("preview",),
}
ALIASES = {
    "lod.faces": {"lod_faces", "faces", "budgets"},
    "export.usd.format": {"usd_format"},
    "batch.seed": {"batch_seed"},
    "bake.texture_sizes": {"texture_sizes", "sizes"},
}


def _model_of(annotation: Any) -> type[BaseModel] | None:
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def config_keys(model: type[BaseModel], prefix: str = "") -> list[tuple[str, type[BaseModel], str, Any]]:
    """(dotted key, owning model, field name, default) for every leaf of the config."""
    out = []
    for name, info in model.model_fields.items():
        key = f"{prefix}{info.alias or name}"
        sub = _model_of(info.annotation)
        if sub is not None:
            out += config_keys(sub, key + ".")
        else:
            default = info.default_factory() if info.default_factory else info.default
            out.append((key, model, name, default))
    return out


def declaration(cls: type, name: str) -> str | None:
    """``def`` or ``ref`` for the class-body declaration of ``name`` in ``cls`` (its own source)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return None
    (node,) = tree.body
    for stmt in node.body:
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and stmt.target.id == name:
            value = stmt.value
            call = value.func if isinstance(value, ast.Call) else None
            called = call.id if isinstance(call, ast.Name) else call.attr if isinstance(call, ast.Attribute) else ""
            if called in REFERENCE_CALLS:
                return "ref"
            given = [k.arg for k in value.keywords] if isinstance(value, ast.Call) else []
            no_default = isinstance(value, ast.Call) and called == "Field" and not value.args
            if no_default and not {"default", "default_factory"} & set(given):
                return "ref"  # a required slot the runner fills from the config (``batch_seed``)
            return "def"
    return None


def signature_defaults() -> Counter:
    """(parameter name, repr of literal default) → count over every function of the runtime packages."""
    found: Counter = Counter()
    for top in ("pipeline", "exporters"):
        for path in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                args = node.args
                positional = args.posonlyargs + args.args
                pairs = list(zip(positional[len(positional) - len(args.defaults) :], args.defaults, strict=True))
                pairs += [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True) if d is not None]
                for arg, default in pairs:
                    try:
                        value = ast.literal_eval(default)
                    except ValueError:
                        continue
                    found[(arg.arg, repr(value))] += 1
    return found


def definition_counts() -> list[tuple[str, int, int, int, int]]:
    """(key, defs, refs, sig, cli) per config key, in the config's order (see the module docstring)."""
    from pipeline.config import Config
    from pipeline.stages import BUILTIN_STAGES

    sigs = signature_defaults()
    clis = cli_defaults()
    rows = []
    for key, owner, name, default in config_keys(Config):
        section = key.split(".")[0]
        names = {name} | ALIASES.get(key, set())
        places: dict[tuple[str, str], str] = {}
        kind = declaration(owner, name)
        if kind:
            places[(owner.__module__ + "." + owner.__qualname__, name)] = kind
        for stage, sections in STAGE_SECTIONS.items():
            if section not in sections:
                continue
            settings = BUILTIN_STAGES[stage].Settings
            for model in [settings, *(_model_of(f.annotation) for f in settings.model_fields.values())]:
                if model is None:
                    continue
                for field in set(model.model_fields) & names:
                    kind = declaration(model, field)
                    if kind:
                        places[(model.__module__ + "." + model.__qualname__, field)] = kind
        kinds = Counter(places.values())
        literal = repr(default.value if hasattr(default, "value") else default)
        plain = default is not None and not isinstance(default, bool)
        sig = sum(sigs[(n, literal)] for n in names) if plain else 0
        cli = sum(clis[(n, literal)] for n in names) if plain and default not in (0, []) else 0
        rows.append((key, kinds["def"], kinds["ref"], sig, cli))
    return rows


def cli_defaults() -> Counter:
    """(option name as a config leaf, repr of literal default) → count over the ``typer.Option`` calls of the CLI.

    ``--fit-points`` counts as ``points``: the CLI prefixes a section's name where one command mixes several.
    """
    found: Counter = Counter()
    for path in (ROOT / "pipeline" / "cli").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "Option" and len(node.args) > 1):
                continue
            flags = [a.value for a in node.args[1:] if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            try:
                value = ast.literal_eval(node.args[0])
            except ValueError:
                continue
            for flag in flags:
                name = flag.split("/")[0].lstrip("-").replace("-", "_")
                for prefix in ("", "fit_"):
                    if name.startswith(prefix):
                        found[(name[len(prefix) :], repr(value))] += 1
    return found


def main() -> int:
    sys.path.insert(0, str(ROOT))
    rows = definition_counts()
    width = max(len(r[0]) for r in rows)
    print(f"{'key':<{width}}  defs  refs  sig  cli")
    for key, defs, refs, sig, cli in rows:
        print(f"{key:<{width}}  {defs:>4}  {refs:>4}  {sig:>3}  {cli:>3}")
    totals = [sum(r[i] for r in rows) for i in (1, 2, 3, 4)]
    multi = sum(1 for r in rows if r[1] > 1)
    print(
        f"{len(rows)} keys: {totals[0]} definitions, {totals[1]} references, {totals[2]} signature defaults, "
        f"{totals[3]} CLI option defaults; {multi} keys defined more than once"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
