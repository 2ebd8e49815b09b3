"""Pins the built-in rule names and their metadata, so adding, renaming or dropping a rule is a
deliberate change (CI dashboards key on these names)."""

from __future__ import annotations

import re

from pipeline.validation import AppliesTo, RuleRegistry

BUILTIN_RULES = [
    "ganhead:StageOpens",
    "ganhead:ReferencedFiles",
    "ganhead:NoTfDiagnostics",
    "ganhead:StageMetadata",
    "ganhead:SkelRootPresent",
    "ganhead:AvatarMetadata",
    "ganhead:LodVariants",
    "ganhead:FiniteValues",
    "ganhead:MeshTopology",
    "ganhead:SubdivisionNone",
    "ganhead:StPrimvarLayout",
    "ganhead:UVsInRange",
    "ganhead:TriangleBudget",
    "ganhead:IndexedPrimvars",
    "ganhead:ZeroAreaFaces",
    "ganhead:ManifoldParts",
    "ganhead:NormalsMatchGeometry",
    "ganhead:SkeletonJoints",
    "ganhead:JointInfluencesConsistent",
    "ganhead:JointIndicesInRange",
    "ganhead:JointWeightsNormalized",
    "ganhead:BlendShapeTargetsMatch",
    "ganhead:BlendShapeOffsetsValid",
    "ganhead:BlendShapeNames",
    "ganhead:SplitWeightsInRange",
    "ganhead:ProbePoses",
    "ganhead:SparseBlendshapes",
    "ganhead:AvatarParts",
    "ganhead:AvatarComplete",
    "ganhead:FiniteInAllVariants",
    "ganhead:TexturesResolve",
    "ganhead:GlbStructure",
    "ganhead:GlbAccessors",
    "ganhead:GlbSkin",
    "ganhead:GlbSkinnedMesh",
    "ganhead:GlbMorphTargets",
    "ganhead:GlbSplitWeightsInRange",
    "ganhead:GlbSparseMorphTargets",
]


def test_builtin_rule_names_are_pinned() -> None:
    assert RuleRegistry(entry_points=False).names() == BUILTIN_RULES


def test_every_rule_has_usable_metadata() -> None:
    for rule in RuleRegistry(entry_points=False).rules():
        assert re.fullmatch(r"ganhead:[A-Z][A-Za-z0-9]+", rule.name)
        assert rule.doc and rule.doc[0].isupper() and rule.doc.endswith("."), rule.name
        assert "ci" in rule.keywords, rule.name
        fmt = "gltf" if rule.applies_to is AppliesTo.GLB_FILE else "usd"
        assert fmt in rule.keywords, rule.name
        assert (rule.applies_to is AppliesTo.USD_PRIM) == bool(rule.prim_types), rule.name
        assert rule.source == "builtin"


def test_suites_partition_by_format() -> None:
    registry = RuleRegistry(entry_points=False)
    gltf = {r.name for r in registry.rules(frozenset({"gltf"}))}
    assert {r.name for r in registry.rules(applies_to=AppliesTo.GLB_FILE)} <= gltf
    assert len(registry.rules(frozenset({"ci"}))) == len(BUILTIN_RULES)
    assert {r.name for r in registry.rules(frozenset({"skel"}))} >= {
        "ganhead:SkeletonJoints",
        "ganhead:JointIndicesInRange",
        "ganhead:ProbePoses",
        "ganhead:GlbSkin",
    }
