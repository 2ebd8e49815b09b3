# Load an imported glb (res://avatar.glb) and print what Godot made of it as one JSON line after
# GODOT_IMPORT_REPORT: its skeletons (bone names, parents), and per mesh instance the blend-shape
# count, whether a skin binds it, and each surface material's albedo and normal textures; and, for
# the blend shape named in res://morph_check.txt ("MESH INDEX"), the base and shaped vertex
# positions of surface 0 as Godot decoded them (the test compares them with the glb's own data).
# Run: godot3 --path PROJECT -s godot_check.gd (after an editor import of the project).
extends SceneTree

func _init():
	var scene = load("res://avatar.glb")
	var out = {"loaded": scene != null}
	if scene != null:
		var root = scene.instance()
		var skeletons = []
		var meshes = []
		var stack = [root]
		while stack.size() > 0:
			var n = stack.pop_back()
			for c in n.get_children():
				stack.append(c)
			if n is Skeleton:
				var bones = []
				for i in range(n.get_bone_count()):
					bones.append({"name": n.get_bone_name(i), "parent": n.get_bone_parent(i)})
				skeletons.append({"name": n.name, "bones": bones})
			if n is MeshInstance and n.mesh != null:
				var mats = []
				for s in range(n.mesh.get_surface_count()):
					var m = n.get_surface_material(s)
					if m == null:
						m = n.mesh.surface_get_material(s)
					var info = {"albedo_texture": false, "normal_texture": false}
					if m is SpatialMaterial:
						info["albedo_texture"] = m.albedo_texture != null
						info["normal_texture"] = m.normal_texture != null and m.normal_enabled
						if m.albedo_texture != null:
							info["albedo_size"] = [m.albedo_texture.get_width(), m.albedo_texture.get_height()]
						if m.normal_texture != null:
							info["normal_size"] = [m.normal_texture.get_width(), m.normal_texture.get_height()]
					mats.append(info)
				meshes.append({"name": n.name, "blend_shapes": n.mesh.get_blend_shape_count(), "surfaces": n.mesh.get_surface_count(), "skinned": n.get_node_or_null(n.skeleton) is Skeleton, "materials": mats})
		out["skeletons"] = skeletons
		out["meshes"] = meshes
		var f = File.new()
		if f.file_exists("res://morph_check.txt") and f.open("res://morph_check.txt", File.READ) == OK:
			var want = f.get_as_text().strip_edges().split(" ")
			f.close()
			out["morph"] = _morph(root, want[0], int(want[1]))
	print("GODOT_IMPORT_REPORT " + to_json(out))
	quit()

func _flat(points):
	var xs = []
	for p in points:
		xs.append(p.x)
		xs.append(p.y)
		xs.append(p.z)
	return xs

func _morph(root, mesh_name, index):
	var stack = [root]
	while stack.size() > 0:
		var n = stack.pop_back()
		for c in n.get_children():
			stack.append(c)
		if n is MeshInstance and n.mesh != null and n.name == mesh_name:
			var base = n.mesh.surface_get_arrays(0)[Mesh.ARRAY_VERTEX]
			var shapes = n.mesh.surface_get_blend_shape_arrays(0)
			if index >= shapes.size():
				return {"error": "blend shape %d of %d" % [index, shapes.size()]}
			return {"mode": n.mesh.blend_shape_mode, "name": n.mesh.get_blend_shape_name(index), "base": _flat(base), "shape": _flat(shapes[index][Mesh.ARRAY_VERTEX])}
	return {"error": "no mesh " + mesh_name}
