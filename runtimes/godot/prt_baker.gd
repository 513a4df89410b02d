# PRT Baker runtime for Godot 4 (GDScript). Relights what `prt-bake … --export DIR --engine godot`
# writes (docs/engines.md): <volume>.godot.json probe matrices and the .glb's mono transfer
# (_CUSTOM0..3 = 9 mono coefficients + albedo at order 3).
#
# Conventions (the same maths as core/engines.py, which tests/engines/ checks in numpy against
# Godot's lm_compute.glsl and scene shader): Godot's frame = glTF's (Y up, right-handed), SH basis
# without the Condon–Shortley sign (0.488603 * y for index 1), lights as radiance SH
# light[i] = Color(r, g, b). LightmapGI capture data hold radiance / PI; the scene shader's
# irradiance formula (c1..c5 below) applied to them gives irradiance / PI (times albedo).
class_name PrtBaker
extends RefCounted

const C1 := 0.429043
const C2 := 0.511664
const C3 := 0.743125
const C4 := 0.886227
const C5 := 0.247708

var doc: Dictionary = {}

func load_volume(path: String) -> bool:
	var text := FileAccess.get_file_as_string(path)
	var parsed = JSON.parse_string(text)
	if typeof(parsed) != TYPE_DICTIONARY:
		push_error("PrtBaker: %s is not a PRT Baker volume file" % path)
		return false
	doc = parsed
	return true

# Probe radiance SH (Godot basis) of every probe under a world light (Array of Color, n_in^2).
func relight_volume(light: Array) -> Array:
	var out := []
	var no: int = int(doc["order"]) * int(doc["order"])
	var ni: int = int(doc["order_in"]) * int(doc["order_in"])
	for p in doc["matrices"].size():
		var m: Array = doc["matrices"][p]
		var r := []
		for a in no:
			var acc := Color(0, 0, 0, 0)
			for b in min(ni, light.size()):
				var e: Array = m[a][b]
				acc += Color(e[0] * light[b].r, e[1] * light[b].g, e[2] * light[b].b, 0.0)
			r.append(acc)
		out.append(r)
	return out

# LightmapGI capture data of the relit probes: 9 colours per point, radiance / PI.
func capture_sh(radiance: Array) -> PackedColorArray:
	var sh := PackedColorArray()
	for r in radiance:
		for i in 9:
			sh.append((r[i] if i < r.size() else Color(0, 0, 0, 0)) / PI)
	return sh

func points() -> PackedVector3Array:
	var pts := PackedVector3Array()
	for p in doc["positions"]:
		pts.append(Vector3(p[0], p[1], p[2]))
	return pts

func tetrahedra() -> PackedInt32Array:
	var t := PackedInt32Array()
	for tet in doc["tetrahedra"]:
		for i in 4:
			t.append(int(tet[i]))
	return t

# Trilinear lookup of relit probe radiance at a Godot-space position (grid of the Blender bake).
func sample(radiance: Array, pos: Vector3) -> Array:
	var tb: Array = doc["to_blender"]
	var s: float = 1.0 / float(doc["unit_scale"])
	var res: Array = doc["resolution"]
	var p0: Array = doc["positions"][0]
	var p1: Array = doc["positions"][doc["positions"].size() - 1]
	var g := []
	for r in 3:
		var b := (tb[r][0] * pos.x + tb[r][1] * pos.y + tb[r][2] * pos.z) * s
		var lo := (tb[r][0] * p0[0] + tb[r][1] * p0[1] + tb[r][2] * p0[2]) * s
		var hi := (tb[r][0] * p1[0] + tb[r][1] * p1[1] + tb[r][2] * p1[2]) * s
		var t := 0.0 if int(res[r]) < 2 else (b - lo) / (hi - lo) * (int(res[r]) - 1)
		g.append(clamp(t, 0.0, int(res[r]) - 1))
	var out := []
	var n: int = radiance[0].size()
	for i in n:
		out.append(Color(0, 0, 0, 0))
	for dx in 2:
		for dy in 2:
			for dz in 2:
				var idx := []
				var w := 1.0
				for r in 3:
					var i0: int = min(int(floor(g[r])), max(int(res[r]) - 2, 0))
					var f: float = g[r] - i0
					var d: int = [dx, dy, dz][r]
					idx.append(min(i0 + d, int(res[r]) - 1))
					w *= f if d == 1 else 1.0 - f
				var p: int = (idx[0] * int(res[1]) + idx[1]) * int(res[2]) + idx[2]
				for i in n:
					out[i] += radiance[p][i] * w
	return out

# Godot's scene-shader irradiance / PI of 9 capture colours at a world normal.
static func capture_irradiance(sh: Array, n: Vector3) -> Color:
	return (C1 * sh[8] * (n.x * n.x - n.y * n.y) + C3 * sh[6] * n.z * n.z + C4 * sh[0] - C5 * sh[6]
		+ 2.0 * C1 * sh[4] * n.x * n.y + 2.0 * C1 * sh[7] * n.x * n.z + 2.0 * C1 * sh[5] * n.y * n.z
		+ 2.0 * C2 * sh[3] * n.x + 2.0 * C2 * sh[1] * n.y + 2.0 * C2 * sh[2] * n.z)

# Mono transfer relight: exit radiance = albedo * sum_i light[i] * t[i] (light in the mesh's frame).
static func relight_mono(custom: Array, light: Array) -> Color:
	# custom = the _CUSTOM0..3 values of one vertex, flattened: t[0..8], albedo r, g, b
	var acc := Color(0, 0, 0, 0)
	for i in 9:
		acc += light[i] * custom[i]
	return Color(acc.r * custom[9], acc.g * custom[10], acc.b * custom[11], 1.0)
