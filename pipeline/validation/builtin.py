"""The built-in rules, in report order: one literal list, so it is easy to grep.

Imported only when a `RuleRegistry` with built-ins is made (the rule modules load usd-core), so
``import pipeline.validation`` stays light.
"""

from __future__ import annotations

from pipeline.validation import (
    rules_files,
    rules_gltf,
    rules_parts,
    rules_safety,
    rules_skel,
    rules_topology,
    rules_usd,
)
from pipeline.validation.rule_spec import Rule


def builtin_rules() -> tuple[Rule, ...]:
    """The built-in rules, in report order (one literal list, so it is easy to grep)."""
    return (
        rules_usd.check_stage_opens,
        rules_safety.check_referenced_files,
        rules_usd.check_no_tf_diagnostics,
        rules_usd.check_stage_metadata,
        rules_usd.check_skel_root_present,
        rules_usd.check_avatar_metadata,
        rules_usd.check_lod_variants,
        rules_usd.check_finite_values,
        rules_usd.check_mesh_topology,
        rules_usd.check_subdivision_none,
        rules_usd.check_st_primvar,
        rules_usd.check_uvs_in_range,
        rules_usd.check_triangle_budget,
        rules_topology.check_indexed_primvars,
        rules_topology.check_zero_area_faces,
        rules_topology.check_manifold_parts,
        rules_topology.check_normals_match_geometry,
        rules_skel.check_skeleton_joints,
        rules_skel.check_joint_influences,
        rules_skel.check_joint_indices_in_range,
        rules_skel.check_joint_weights_normalized,
        rules_skel.check_blendshape_targets,
        rules_skel.check_blendshape_offsets,
        rules_skel.check_blendshape_names,
        rules_skel.check_split_weights_in_range,
        rules_skel.check_probe_poses,
        rules_topology.check_sparse_blendshapes,
        rules_parts.check_avatar_parts,
        rules_safety.check_avatar_complete,
        rules_safety.check_finite_in_all_variants,
        rules_files.check_textures_resolve,
        rules_gltf.check_glb_structure,
        rules_gltf.check_glb_accessors,
        rules_gltf.check_glb_skin,
        rules_safety.check_glb_skinned_mesh,
        rules_gltf.check_glb_morph_targets,
        rules_gltf.check_glb_split_weights,
        rules_topology.check_glb_sparse_morph_targets,
    )
