"""EEVEE renders of probe-lit spheres against the core's evaluation (``core.volume_ops``).

Scene (``volume_scenes``): ground, a wall lit by a sun from −x, a dim sky; a 7×3×3 Light Probe
Volume baked at order 3 × 5 (256 rays per probe, one bounce); three small spheres lit by the
probes: in the open, near the wall's lit face, in its shadow. An orthographic front camera
(184×64, 1 sample, Standard view, tiny film filter) sees every sphere; each pixel well inside a
sphere's silhouette is compared with the core's value at that pixel's surface point
(analytic sphere): the relit probes interpolated at the origin plus the gradient
(``volume_ops.sample``, ``gradients``, ``extrapolate``) — or, per pixel, trilinear at the
biased shading point — turned into irradiance at the normal (``sh_ops``) × albedo/π.
"""
import importlib
import math

import bpy
import numpy as np
import pytest

import preview_scenes as PS
import volume_scenes as V

# Measured (bpy 5.2, EEVEE on Mesa llvmpipe, this scene): max |EEVEE − core| / the brightest
# sphere pixel = 3.1e-3 per object, 3.3e-3 per pixel (mean 7e-4): the half-float film and the
# icosphere's interpolated normals against the analytic sphere. The tolerances keep a ×3 margin.
# (Per pixel with the texture unit's Linear filtering instead: 4.9e-2, see docs/volumes.md.)
TOL_OBJECT = 0.01
TOL_PIXEL = 0.01


def _mods(addon):
    base = addon.__name__
    return {n: importlib.import_module(f"{base}.{p}") for n, p in (
        ("runner", "addon.products.volume_sh.runner"), ("lighting", "addon.lighting"), ("probe_lit", "addon.products.volume_sh.probe_lit"),
        ("preview", "addon.preview.objects"), ("volume_ops", "core.volume_ops"), ("sh", "core.sh"),
        ("sh_ops", "core.sh_ops"))}


@pytest.fixture
def baked(addon, clean_scene):
    """The baked wall scene, spheres probe-lit (left out of the bake), camera set up."""
    m = _mods(addon)
    scene = clean_scene
    ground, wall, vol, spheres = V.wall_scene(addon, scene)
    V.volume_settings(vol, samples=256, surface_samples=64)
    for s in spheres.values():
        s.prt_probe.mode = "OBJECT"  # dynamic: no part of the static scene
    r = m["runner"].VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    assert sorted(r.excluded) == sorted(spheres)
    V.front_camera(scene)
    PS.setup_render(scene, m["preview"].eevee_engine_id(), res=64)
    scene.render.resolution_x, scene.render.resolution_y = 184, 64
    m["lighting"].update_scene(scene, bpy.context.evaluated_depsgraph_get())
    return m, scene, vol, spheres, r.bake.result


def _irradiance_exit(m, R, N, albedo):
    """albedo/π · max(E(N), 0) with E from radiance SH R (n, 9, 3) or (9, 3), bands 0–2 (core)."""
    sh, sh_ops = m["sh"], m["sh_ops"]
    A = np.array([sh_ops.cosine_lobe_a(int(l)) for l in sh.band_of(3)])
    Y = sh.eval_basis(N, 3) * A
    R = np.asarray(R, dtype=np.float64)
    E = Y @ R[:9] if R.ndim == 2 else np.einsum("nk,nkc->nc", Y, R[:, :9])
    return np.maximum(E, 0.0) * np.asarray(albedo) / math.pi


def _core_object(m, vol, L, origin, P, N, albedo):
    vo = m["volume_ops"]
    rad = vol.relight(L)
    grad = vol.gradients(rad)
    s = vo.sample(vol, rad, np.asarray(origin)[None], visibility=False)
    Pn = vol.grid.count
    G = np.einsum("nc,nc...->n...", s.weights, grad.reshape((Pn,) + grad.shape[3:])[s.corners])[0]
    R = vo.extrapolate(np.broadcast_to(s.coefficients[0], (len(P),) + s.coefficients[0].shape),
                       np.broadcast_to(G, (len(P),) + G.shape), P - np.asarray(origin))
    return _irradiance_exit(m, R, N, albedo)


def _core_pixel(m, vol, L, P, N, albedo, bias=0.3):
    vo = m["volume_ops"]
    rad = vol.relight(L)
    h = vol.grid.spacing
    ng = N / h
    ng /= np.linalg.norm(ng, axis=1, keepdims=True)
    g = np.clip((P - vol.grid.lo) / h + bias * ng, 0.0, np.array(vol.grid.resolution) - 1)
    s = vo.sample(vol, rad, vol.grid.lo + g * h, leak_rule=False)  # plain trilinear
    return _irradiance_exit(m, s.coefficients, N, albedo)


def _measure(m, scene, vol_obj, spheres, result, tmp_path, name, mode):
    img = PS.render_still(scene, tmp_path / f"{name}.exr")[..., :3]
    L = m["lighting"].stored(scene)[:25]
    vol = m["volume_ops"].Volume.from_result(result)
    out = {}
    for sname, obj in spheres.items():
        c = np.array(obj.matrix_world.translation)
        mask, P, N = V.sphere_hits(scene, c, V.RADIUS)
        got = img[mask]
        if mode == "OBJECT":
            want = _core_object(m, vol, L, c, P, N, V.ALBEDO)
        else:
            want = _core_pixel(m, vol, L, P, N, V.ALBEDO)
        bare = _irradiance_exit(m, L[:9], N, V.ALBEDO)
        out[sname] = {"got": got, "want": want, "bare": bare, "N": N}
    scale = max(float(v["want"].max()) for v in out.values())
    return out, scale


def test_per_object_render_matches_core_and_differs_from_world(baked, tmp_path):
    m, scene, vol_obj, spheres, result = baked
    for s in spheres.values():
        m["probe_lit"].setup(s, scene, vol_obj, "OBJECT")
    out, scale = _measure(m, scene, vol_obj, spheres, result, tmp_path, "object", "OBJECT")
    errs = {n: float(np.abs(v["got"] - v["want"]).max()) / scale for n, v in out.items()}
    print("per-object max |EEVEE - core| / peak:", {n: round(e, 6) for n, e in errs.items()},
          "peak", round(scale, 4), "pixels", {n: len(v["got"]) for n, v in out.items()})
    assert all(len(v["got"]) > 40 for v in out.values())
    assert max(errs.values()) < TOL_OBJECT, errs
    lum = {n: float(v["got"].mean()) for n, v in out.items()}
    # darker in the wall's shadow than in the open
    assert lum["Shadow"] < 0.6 * lum["Open"], lum
    # the side facing the lit wall (+x normals) is brighter near the wall than in the open
    facing = {n: float(v["got"][v["N"][:, 0] > 0.5].mean()) for n, v in out.items()}
    assert facing["Near"] > 1.15 * facing["Open"], facing
    # the bare world SH (no shadows, no bounce) is measurably different
    rel = {n: float(np.abs(v["got"] - v["bare"]).mean() / v["bare"].mean()) for n, v in out.items()}
    print("luminance", lum, "+x side", facing, "vs bare world SH (mean rel. diff)", rel)
    assert rel["Shadow"] > 0.4 and rel["Near"] > 0.05, rel


def test_per_object_follows_the_object_when_it_moves(baked, tmp_path):
    """Moving a sphere from the open into the shadow updates it (depsgraph handler)."""
    m, scene, vol_obj, spheres, result = baked
    s = spheres["Open"]
    m["probe_lit"].setup(s, scene, vol_obj, "OBJECT")
    node = s.material_slots[0].material.node_tree.nodes["PRT Probe Lit"]
    before = node.inputs["E0 R 1"].default_value
    s.location = (1.6, 0.0, 0.35)
    bpy.context.view_layer.update()  # runs depsgraph_update_post
    assert tuple(node.inputs["Origin"].default_value) == pytest.approx((1.6, 0.0, 0.35))
    assert node.inputs["E0 R 1"].default_value < 0.7 * before
    # a lighting change updates it too (sun off: only the sky is left)
    sun = bpy.data.objects["Sun"]
    sun.data.energy = 0.0
    bpy.context.view_layer.update()
    assert node.inputs["E0 R 1"].default_value < 0.9 * before


def test_animated_object_renders_each_frame_headless(baked, tmp_path):
    """A sphere rolling from the open into the shadow: frame_change_post sets each frame."""
    m, scene, vol_obj, spheres, result = baked
    s = spheres["Open"]
    for o in (spheres["Near"], spheres["Shadow"]):
        o.hide_render = True
    m["probe_lit"].setup(s, scene, vol_obj, "OBJECT")
    for frame, loc in ((1, (-1.5, 0.0, 0.5)), (2, (1.6, 0.0, 0.35))):
        s.location = loc
        s.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 2
    scene.frame_set(1)
    scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    L = m["lighting"].stored(scene)[:25]
    vol = m["volume_ops"].Volume.from_result(result)
    means = []
    for f, loc in ((1, (-1.5, 0.0, 0.5)), (2, (1.6, 0.0, 0.35))):
        img = PS.read_exr(str(tmp_path / f"anim_{f:04d}.exr"))[..., :3]
        mask, P, N = V.sphere_hits(scene, loc, V.RADIUS)
        want = _core_object(m, vol, L, np.array(loc), P, N, V.ALBEDO)
        err = float(np.abs(img[mask] - want).max() / want.max())
        assert err < TOL_OBJECT, (f, err)
        means.append(float(img[mask].mean()))
    assert means[1] < 0.6 * means[0], means


def test_per_pixel_render_matches_core(baked, tmp_path):
    m, scene, vol_obj, spheres, result = baked
    for s in spheres.values():
        m["probe_lit"].setup(s, scene, vol_obj, "PIXEL")
    out, scale = _measure(m, scene, vol_obj, spheres, result, tmp_path, "pixel", "PIXEL")
    vol = m["volume_ops"].Volume.from_result(result)
    errs = {n: float(np.abs(v["got"] - v["want"]).max()) / scale for n, v in out.items()}
    mean_errs = {n: float(np.abs(v["got"] - v["want"]).mean()) / scale for n, v in out.items()}
    print("per-pixel max |EEVEE - core| / peak:", {n: round(e, 6) for n, e in errs.items()},
          "mean", {n: round(e, 6) for n, e in mean_errs.items()})
    assert max(errs.values()) < TOL_PIXEL, errs
    lum = {n: float(v["got"].mean()) for n, v in out.items()}
    assert lum["Shadow"] < 0.6 * lum["Open"], lum
    # a lighting change refills the atlas from the matrices (sun off: only the sky is left)
    atlas = m["probe_lit"].atlas_image(vol_obj)
    before = np.empty(len(atlas.pixels), np.float32)
    atlas.pixels.foreach_get(before)
    bpy.data.objects["Sun"].data.energy = 0.0
    bpy.context.view_layer.update()
    after = np.empty(len(atlas.pixels), np.float32)
    atlas.pixels.foreach_get(after)
    st = m["probe_lit"].volume_state(vol_obj)
    want = m["probe_lit"].probe_lit_group.atlas_pixels(
        vol.relight(m["lighting"].stored(scene)[:25])).ravel()
    assert np.abs(after - before).max() > 0.05 and np.allclose(after, want, atol=1e-6)
    assert st.atlas_sig == st.lsig
