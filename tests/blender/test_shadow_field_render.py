"""EEVEE renders of a ground darkened by a ball's shadow field (the preview reads the ball's
transform in the shader), against the analytic AO of a sphere and the core's attenuation.

Ground 4 × 4 under an orthographic top camera (32 × 32 px, 1 sample), its preview material a
white emission (the radiance of any PRT preview) scaled by the shadow nodes; the ball (radius
0.5) hidden from the camera. Expected per pixel: 1 − (r/d)² · cos β, the cosine-weighted
solid angle a sphere of radius r at distance d hides from a receiver whose normal is at β from
it (exact while it is above the horizon)."""
import importlib

import bpy
import numpy as np

import preview_scenes as PS
from tests.blender import scenes

TOL = 0.04  # icosphere vs sphere, an 8² cube map resampled to 64 × 32, half-float film


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _expected(centre, r, res=32, scale=4.0):
    xy = PS.pixel_world_xy(res, scale)
    p = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=-1)
    v = np.asarray(centre) - p
    d = np.linalg.norm(v, axis=-1)
    cosb = np.maximum(v[..., 2] / d, 0.0)
    return 1.0 - np.minimum(1.0, (r / d) ** 2) * cosb


def test_ground_darkens_under_the_moving_ball_in_eevee(clean_scene, addon, tmp_path):
    scene = clean_scene
    ground = scenes.add_grid("Ground", size=4.0, subdivisions=4)
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0.4, -0.3, 0.8), subdivisions=4)
    ball.visible_camera = False
    mats = _m(addon, "addon.preview.materials")

    def white(tree):
        n = tree.nodes.new("ShaderNodeRGB")
        n.outputs[0].default_value = (1.0, 1.0, 1.0, 1.0)
        return n, n.outputs[0]

    mats.assign(ground, lambda i, n, orig: mats.build(ground, i, n, orig, "NODES", white, False, 1.0))
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", order=3, shells=4, pca=8, resolution=8,
                                         samples=128) == {"FINISHED"}
    mat = ground.material_slots[0].material
    assert mat.node_tree.nodes.get("PRT Shadows") is not None  # attached by the bake
    PS.ortho_camera(scene, scale=4.0)
    engine = _m(addon, "addon.preview.objects").eevee_engine_id()
    PS.setup_render(scene, engine, res=32)
    # frame 1 where the ball is, frame 2 after it moved: the shader follows without Python
    ball.keyframe_insert("location", frame=1)
    ball.location = (-0.6, 0.5, 1.3)
    ball.keyframe_insert("location", frame=2)
    for frame, centre in ((1, (0.4, -0.3, 0.8)), (2, (-0.6, 0.5, 1.3))):
        scene.frame_set(frame)
        img = PS.render_still(scene, tmp_path / f"f{frame}.exr")[..., 0]
        want = _expected(centre, 0.5)
        err = np.abs(img - want)
        print(frame, float(err.max()), float(err.mean()), float(img.min()))
        assert err.max() < TOL and img.min() < (0.7 if frame == 1 else 0.9)  # a visible shadow
    # the core's attenuation (AO field, cosine normal mode, uniform light) agrees as well
    sf, sh_lights = _m(addon, "core.shadow_field"), _m(addon, "core.sh_lights")
    st = _m(addon, "addon.products.shadow_field.writer")
    xy = PS.pixel_world_xy(32, 4.0).reshape(-1, 2)
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    core = sf.attenuation(sf.Caster(st.read(ball), np.array(ball.location)), sh_lights.constant(3), pts,
                          np.tile([0.0, 0.0, 1.0], (len(pts), 1)), normal_mode="cosine")[:, 0]
    assert np.abs(core.reshape(32, 32) - img).max() < TOL
