"""The probe-volume test scene (a helper module, no tests here; kept small: 2 shared cores).

Ground (6 × 6 m grid at z = 0) and a wall (closed box 0.1 × 2 × 1.5 m centred at x = 1), a sun
from −x (35° elevation: the wall's −x face is lit, its shadow falls at x > 1.05), a dim blue
sky. A Light Probe Volume whose EEVEE sample positions are x = −2.2 … 2.3 (7: none inside the wall), y = −1 … 1 (3),
z = 0.2 … 1.4 (3). Three small probe-lit spheres (radius 0.2) along y = 0: **open** sky at
x = −1.5, **near** the lit face at x = 0.6 and in the wall's **shadow** at x = 1.6.
"""
import math

import bpy
import numpy as np

import preview_scenes as PS
import scenes as S

SPHERES = {"Open": (-1.5, 0.0, 0.5), "Near": (0.55, 0.0, 0.5), "Shadow": (1.6, 0.0, 0.35)}
RADIUS = 0.2
SUN_ELEVATION = 35.0
RES = (7, 3, 3)
ALBEDO = (0.8, 0.8, 0.8)


def volume_mod(addon):
    return PS.mod(addon, "products.volume_sh.object")


def add_wall(name="Wall", center=(1.0, 0.0, 0.75), size=(0.1, 2.0, 1.5), cuts=5):
    """A closed box with split (sharp) edges, each face a (cuts+1)² grid: the per-vertex bake
    then sees each face with its own normal, as a render does."""
    import bmesh

    bm = bmesh.new()
    try:
        bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
        bm.normal_update()
        sharp = [e for e in bm.edges if len(e.link_faces) == 2
                 and e.link_faces[0].normal.dot(e.link_faces[1].normal) < 0.5]
        bmesh.ops.split_edges(bm, edges=sharp)
        for v in bm.verts:
            v.co = (v.co.x * size[0] + center[0], v.co.y * size[1] + center[1], v.co.z * size[2] + center[2])
        mesh = bpy.data.meshes.new(name)
        bm.to_mesh(mesh)
    finally:
        bm.free()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def add_volume(addon, name="Volume", res=RES, lo=(-2.2, -1.0, 0.2), hi=(2.3, 1.0, 1.4)):
    """A Light Probe Volume whose EEVEE samples run from ``lo`` to ``hi``."""
    vo = volume_mod(addon)
    lo, hi = np.array(lo), np.array(hi)
    half = (hi - lo) / 2 / vo.sample_local(res)
    return vo.add(bpy.context, name, location=tuple((lo + hi) / 2), scale=tuple(half), resolution=res)


def diffuse_material(name, color):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def add_probe_sphere(name, location, radius=RADIUS, color=ALBEDO):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=radius, location=location)
    obj = bpy.context.object
    obj.name = obj.data.name = name
    bpy.ops.object.shade_smooth()
    obj.data.materials.append(diffuse_material(f"{name} Mat", color))
    return obj


def wall_scene(addon, scene, spheres=SPHERES):
    ground = S.add_grid("Ground", size=6.0, subdivisions=8)
    wall = add_wall()
    PS.color_world(scene, color=(0.2, 0.25, 0.3), strength=1.0)
    # The sun shines along its local -Z: tilt it so it comes from -x at SUN_ELEVATION.
    PS.add_sun(rotation=(0.0, -math.radians(90.0 - SUN_ELEVATION), 0.0), energy=4.0, angle_deg=12.0,
               color=(1.0, 1.0, 1.0))
    vol = add_volume(addon)
    objs = {n: add_probe_sphere(n, loc) for n, loc in spheres.items()}
    S.select(ground)
    return ground, wall, vol, objs


def volume_settings(vol, samples=256, surface_samples=64, order=3, order_in=5, bounces=1, seed=0):
    s = vol.prt_volume
    s.samples, s.surface_samples, s.order, s.order_in, s.bounces, s.seed = (samples, surface_samples, order,
                                                                          order_in, bounces, seed)


def front_camera(scene, center=(0.25, 0.0, 0.75), scale=4.6, res=(184, 64)):
    """Orthographic camera at y = −6 looking along +y, covering x −2.05 … 2.55."""
    cam = bpy.data.cameras.new("FrontCam")
    cam.type, cam.ortho_scale = "ORTHO", scale
    obj = bpy.data.objects.new("FrontCam", cam)
    obj.location = (center[0], -6.0, center[2])
    obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    scene.collection.objects.link(obj)
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = res
    return obj


def pixel_rays(scene):
    """World (x, z) of every pixel centre of the front camera, (H, W, 2), row 0 = bottom."""
    cam = scene.camera
    w, h = scene.render.resolution_x, scene.render.resolution_y
    scale = cam.data.ortho_scale
    sx, sz = (scale, scale * h / w) if w >= h else (scale * w / h, scale)
    cx, cz = cam.location.x, cam.location.z
    xs = cx + ((np.arange(w) + 0.5) / w - 0.5) * sx
    zs = cz + ((np.arange(h) + 0.5) / h - 0.5) * sz
    xx, zz = np.meshgrid(xs, zs)
    return np.stack([xx, zz], axis=-1)


def sphere_hits(scene, center, radius, shrink=0.9):
    """Pixels whose centre ray (along +y) hits the sphere within ``shrink`` × its radius
    (away from the silhouette): ``mask (H, W)``, world points ``P (n, 3)``, normals ``N (n, 3)``."""
    xz = pixel_rays(scene)
    c = np.asarray(center, dtype=np.float64)
    dx, dz = xz[..., 0] - c[0], xz[..., 1] - c[2]
    r2 = dx * dx + dz * dz
    mask = r2 < (shrink * radius) ** 2
    dy = -np.sqrt(np.maximum(radius * radius - r2[mask], 0.0))  # the side facing the camera (−y)
    P = np.stack([xz[..., 0][mask], c[1] + dy, xz[..., 1][mask]], axis=1)
    N = (P - c) / radius
    return mask, P, N
