"""Scene → arrays: everything the bake needs, read from the evaluated depsgraph.

Nothing here writes Blender data (viewport-hiding flags are cleared for a moment and put back,
see :func:`render_visibility`). :func:`gather_steps` resolves the roles of the objects that
*render* (Blender's bake rules, not viewport hiding: ``docs/blender.md`` ▸ Visibility), reads
each evaluated mesh (modifiers applied) with ``foreach_get`` into float32/int32 arrays,
triangulates through ``loop_triangles`` (n-gons are fine), transforms to world space and derives
a per-vertex albedo from the materials. Every other evaluated instance that renders (collection
instances, Geometry Nodes instances, curves and text with a bevel or extrusion) is added as an
occluder, merged per instancer. Problems the user must fix raise ``ValueError`` naming the
object; work-arounds (e.g. an unsupported material) go to the Log.

Front faces: triangles reach the core wound counter-clockwise around the *world* normal. A
mirroring world matrix (negative determinant) reverses the winding of the object's triangles,
so it is flipped back; a closed mesh whose normals all face inwards is baked from outside,
as Cycles shades it (back faces shade with the flipped normal), with a warning.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import meshprep, transfer
from ..core.color import srgb_to_linear
from . import nodes
from .storage import helpers, mesh_attributes

DEFAULT_ALBEDO = 0.8          # Blender's default surface colour (no material)
ROLE_MAP = {"RECEIVER": "receiver", "REFLECTOR": "reflector", "BLOCKER": "blocker"}
RECEIVER_TYPES = {"MESH"}
# Object types whose evaluated geometry (a mesh in the depsgraph's instance list) occludes.
OCCLUDER_TYPES = {"MESH", "CURVE", "FONT", "SURFACE", "META"}
TYPE_LABEL = {"CURVE": "curve", "FONT": "text", "SURFACE": "surface", "META": "metaball"}
TEST_PAUSE_ENV = "PRT_TEST_PAUSE"  # tests only: "phase=seconds,...", see test_pause()


@dataclass
class ObjectInput:
    """One object's bake input (world space) plus what the writer needs afterwards."""

    name: str                       # object name (also the core MeshInput name)
    role: str                       # "receiver" | "reflector" | "blocker"
    positions: np.ndarray           # (V, 3) float32, world space
    faces: np.ndarray               # (F, 3) int32 (loop_triangles, the mesh's own winding)
    normals: np.ndarray             # (V, 3) float32, world space, unit (the side that is baked)
    albedo: np.ndarray | float      # (V, 3) float32 or a scalar
    local_positions: np.ndarray     # (V, 3) float32, object space (for the helper mesh)
    matrix_world: np.ndarray        # (4, 4) float64 at extraction time
    vertex_count: int
    topology_hash: str
    store_on_mesh: bool             # True: write on obj.data; False: helper mesh + GN modifier
    notes: list = field(default_factory=list)
    flip_winding: bool = False      # world triangles are ``faces`` reversed (mirror / inside-out)

    @property
    def world_faces(self) -> np.ndarray:
        """Triangles wound counter-clockwise around the world normal (what the core needs)."""
        return self.faces[:, [0, 2, 1]] if self.flip_winding else self.faces

    def mesh_input(self):
        return transfer.MeshInput(name=self.name, positions=self.positions, faces=self.world_faces,
                                  normals=self.normals, albedo=self.albedo, role=self.role)


def test_pause(phase: str):
    """Tests only: sleep where ``PRT_TEST_PAUSE`` names ``phase`` (``"extract=0.5,save=2"``)
    and say so on stderr, so a signal test can hit an exact moment (``open``, each ``extract``
    step, ``render``, ``save``). Does nothing when the variable is unset."""
    spec = os.environ.get(TEST_PAUSE_ENV)
    if not spec:
        return
    for item in spec.split(","):
        name, _, secs = item.partition("=")
        if name.strip() == phase:
            print(f"prt_bake: test pause: {phase}", file=sys.stderr, flush=True)
            time.sleep(float(secs or 0))


# ---------------------------------------------------------------- visibility (render rules)
def _render_layer_collections(view_layer):
    """Layer collections whose objects render: not excluded and not *Disable in Renders*,
    with every parent likewise."""
    out, stack = [], [view_layer.layer_collection]
    while stack:
        lc = stack.pop()
        if lc.exclude or lc.collection.hide_render:
            continue
        out.append(lc)
        stack.extend(lc.children)
    return out


def render_visible_set(view_layer) -> set:
    """``as_pointer()`` of every object of the view layer that renders (any type)."""
    ptrs = set()
    for lc in _render_layer_collections(view_layer):
        for obj in lc.collection.objects:
            if not obj.hide_render:
                ptrs.add(obj.as_pointer())
    return ptrs


def is_render_visible(obj, view_layer, visible_set=None) -> bool:
    if obj.hide_render:
        return False
    vis = render_visible_set(view_layer) if visible_set is None else visible_set
    return obj.as_pointer() in vis


def _viewport_visible(obj, view_layer) -> bool:
    try:
        return obj.visible_get(view_layer=view_layer)
    except TypeError:
        return obj.visible_get()


def _own_geometry_renders(obj) -> bool:
    """False for a particle / vertex / face instancer whose own mesh is hidden in renders."""
    return not (obj.is_instancer and not obj.show_instancer_for_render)


def not_rendered_reason(obj, view_layer, visible_set=None) -> str:
    """Why ``obj`` does not render (so cannot take part in a bake), or '' when it does."""
    if obj.hide_render:
        return "it is disabled in renders (Outliner camera icon, Object ▸ Visibility ▸ Renders)"
    if not is_render_visible(obj, view_layer, visible_set):
        return "its collections are excluded from the view layer or disabled in renders"
    if not _own_geometry_renders(obj):
        return "it is an instancer whose own mesh is hidden in renders (Instancing ▸ Show Instancer: Render)"
    return ""


# ---------------------------------------------------------------- roles
def effective_role(obj, selected: bool, receivers: set | None = None) -> str | None:
    """Role of ``obj`` in a bake: "receiver", "reflector", "blocker" or None (ignored).

    ``receivers`` (a set of names) overrides the AUTO rule "receiver if selected". Ray
    visibility is applied by :func:`ray_visibility_role`.
    """
    role = getattr(getattr(obj, "prt", None), "role", "AUTO")
    if role == "IGNORE":
        return None
    if getattr(getattr(obj, "prt_probe", None), "mode", "NONE") != "NONE":
        return None  # lit by a probe volume: a moving object, no part of any static bake
    if role == "AUTO":
        is_rx = (obj.name in receivers) if receivers is not None else selected
        return "receiver" if is_rx else "reflector"
    if receivers is not None and obj.name in receivers:
        return "receiver"
    return ROLE_MAP[role]


def ray_visibility_role(obj, role: str | None) -> str | None:
    """Blender's ray visibility (Object ▸ Visibility ▸ Ray Visibility) on an occluder's role:
    *Shadow* off → it occludes nothing (ignored); *Diffuse* off → it occludes but reflects no
    bounce light (blocker). Receivers keep their role (see :func:`ray_visibility_notes`)."""
    if role in (None, "receiver"):
        return role
    if not getattr(obj, "visible_shadow", True):
        return None
    if role == "reflector" and not getattr(obj, "visible_diffuse", True):
        return "blocker"
    return role


def ray_visibility_notes(obj, role, interreflected: bool) -> list:
    """What the bake cannot follow for a receiver with ray visibility switched off."""
    if role != "receiver":
        return []
    out = []
    if not getattr(obj, "visible_shadow", True):
        out.append("Ray Visibility ▸ Shadow is off, but a receiver still shadows itself and others in the bake")
    if interreflected and not getattr(obj, "visible_diffuse", True):
        out.append("Ray Visibility ▸ Diffuse is off, but a receiver still reflects bounce light in the bake")
    return out


def candidate_objects(view_layer, visible_set=None):
    """Mesh objects of the view layer that render (Blender's bake rules; viewport hiding —
    eye, monitor, hidden collections — does not matter)."""
    vis = render_visible_set(view_layer) if visible_set is None else visible_set
    return [obj for obj in view_layer.objects
            if obj.type == "MESH" and not obj.hide_render and obj.as_pointer() in vis
            and _own_geometry_renders(obj)]


def _auto_selected(obj, view_layer) -> bool:
    # A hidden object cannot be selected by the user: a stale selection flag is no intent.
    return obj.select_get(view_layer=view_layer) and _viewport_visible(obj, view_layer)


def resolve_roles(view_layer, receivers=None, visible_set=None):
    """``[(obj, role)]`` for every rendered mesh object taking part (roles, then ray visibility)."""
    rx = set(receivers) if receivers is not None else None
    result = []
    for obj in candidate_objects(view_layer, visible_set):
        role = ray_visibility_role(obj, effective_role(obj, _auto_selected(obj, view_layer), rx))
        if role is not None:
            result.append((obj, role))
    return result


@contextlib.contextmanager
def render_visibility(view_layer):
    """Temporarily clear viewport-only hiding of everything that renders, so the viewport
    depsgraph evaluates it; every flag is put back on exit (also on errors).

    Blender does not evaluate objects disabled in viewports (monitor icon, also on collections)
    and leaves eye-hidden objects and instancers out of ``depsgraph.object_instances``; a render
    (and Blender's own bake) sees them all. Yields the list of what was changed (empty: nothing
    was hidden, the depsgraph is used as it is).
    """
    changes = []  # (undo callable, label)

    def show(struct, attr, label):
        try:
            setattr(struct, attr, False)
        except (AttributeError, TypeError, RuntimeError):
            return  # linked (read-only) data stays as it is
        changes.append((lambda s=struct, a=attr: setattr(s, a, True), label))

    def unhide(obj):
        try:
            obj.hide_set(False, view_layer=view_layer)
        except RuntimeError:
            return
        changes.append((lambda o=obj: o.hide_set(True, view_layer=view_layer), obj.name))

    vis = render_visible_set(view_layer)
    try:
        for lc in _render_layer_collections(view_layer):
            coll = lc.collection
            if lc.hide_viewport:
                show(lc, "hide_viewport", coll.name)
            if coll.hide_viewport:
                show(coll, "hide_viewport", coll.name)
        instanced = []
        for obj in view_layer.objects:
            if obj.as_pointer() not in vis or obj.hide_render:
                continue
            if obj.hide_viewport:
                show(obj, "hide_viewport", obj.name)
            if obj.hide_get(view_layer=view_layer):
                unhide(obj)
            if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
                instanced.append(obj.instance_collection)
        seen = set()
        while instanced:  # members of instanced collections follow their own viewport flags
            coll = instanced.pop()
            if coll.as_pointer() in seen or coll.hide_render:
                continue
            seen.add(coll.as_pointer())
            if coll.hide_viewport:
                show(coll, "hide_viewport", coll.name)
            instanced.extend(coll.children)
            for obj in coll.objects:
                if obj.hide_viewport and not obj.hide_render:
                    show(obj, "hide_viewport", obj.name)
                if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
                    instanced.append(obj.instance_collection)
        yield [label for _, label in changes]
    finally:
        for undo, _ in reversed(changes):
            try:
                undo()
            except (ReferenceError, RuntimeError, AttributeError):
                pass


# ---------------------------------------------------------------- meshes
def _read(collection, key, count, width, dtype):
    buf = np.empty(count * width, dtype=dtype)
    if count:
        collection.foreach_get(key, buf)
    return buf.reshape(count, width) if width > 1 else buf


def read_positions(mesh) -> np.ndarray:
    v = len(mesh.vertices)
    pos = mesh.attributes.get("position")
    if pos is not None:
        return _read(pos.data, "vector", v, 3, np.float32)
    return _read(mesh.vertices, "co", v, 3, np.float32)


def read_triangles(mesh) -> np.ndarray:
    # loop_triangles are computed lazily (Blender >= 4.0): no calc_loop_triangles() needed
    return _read(mesh.loop_triangles, "vertices", len(mesh.loop_triangles), 3, np.int32)


def read_vertex_normals(mesh) -> np.ndarray:
    v = len(mesh.vertices)
    if hasattr(mesh, "vertex_normals"):
        return _read(mesh.vertex_normals, "vector", v, 3, np.float32)
    return _read(mesh.vertices, "normal", v, 3, np.float32)


def read_corner_verts(mesh) -> np.ndarray:
    return _read(mesh.loops, "vertex_index", len(mesh.loops), 1, np.int32)


def _same_topology(orig, ev) -> bool:
    if len(orig.vertices) != len(ev.vertices) or len(orig.loops) != len(ev.loops):
        return False
    if len(orig.polygons) != len(ev.polygons):
        return False
    return np.array_equal(read_corner_verts(orig), read_corner_verts(ev))


def _mesh_exclusive(obj) -> bool:
    """The object's mesh is used by this object only and may be edited."""
    me = obj.data
    users = me.users - (1 if me.use_fake_user else 0)
    return users <= 1 and me.library is None and not getattr(me, "override_library", None)


def _check_geometry(name, pos, faces):
    if len(pos) == 0:
        raise ValueError(f"Object {name!r} has no vertices")
    if len(faces) == 0:
        raise ValueError(f"Object {name!r} has no faces (a PRT bake needs a surface)")
    if not np.all(np.isfinite(pos)):
        bad = int((~np.isfinite(pos)).any(axis=1).sum())
        raise ValueError(f"Object {name!r} has {bad} vertices with NaN or infinite coordinates")
    p = pos.astype(np.float64)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    extent = float(np.ptp(p, axis=0).max()) if len(p) else 0.0
    if not np.isfinite(area) or area <= 1e-12 * max(extent * extent, 1e-12) or area == 0.0:
        raise ValueError(f"Object {name!r} has zero surface area (degenerate faces only)")


def render_mismatch(obj, skip=()) -> str:
    """Why ``obj``'s render-time mesh differs from the viewport one a bake uses ('' if not).

    The bake reads the viewport depsgraph; data stored by vertex index is then wrong for a
    render that evaluates another topology (e.g. Subdivision render levels above viewport).
    ``skip``: names of add-on modifiers to ignore besides the products' copy modifiers.
    """
    for m in obj.modifiers:
        if m.name in skip or helpers.is_copy_modifier(m):
            continue
        if m.show_viewport != m.show_render:
            return f"modifier '{m.name}' is enabled differently for viewport and render"
        if m.type in {"SUBSURF", "MULTIRES"} and m.show_viewport and m.levels != m.render_levels:
            kind = "Subdivision" if m.type == "SUBSURF" else "Multires"
            return f"{kind} '{m.name}' has viewport level {m.levels} but render level {m.render_levels}"
    return ""


def extract_object(obj, depsgraph, role: str, log=None, need_albedo=True) -> ObjectInput:
    """Read ``obj``'s evaluated mesh into an :class:`ObjectInput` (world space)."""
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.data
    name = obj.name
    local = read_positions(mesh)
    faces = read_triangles(mesh)
    _check_geometry(name, local, faces)
    mw = np.array(ev.matrix_world, dtype=np.float64)
    lin, tr = mw[:3, :3], mw[:3, 3]
    if abs(np.linalg.det(lin)) < 1e-30:
        raise ValueError(f"Object {name!r} has zero scale")
    world = (local.astype(np.float64) @ lin.T + tr).astype(np.float32)
    if not np.all(np.isfinite(world)):
        raise ValueError(f"Object {name!r} has NaN or infinite coordinates after its transform")
    n_local = read_vertex_normals(mesh).astype(np.float64)
    nmat = np.linalg.inv(lin).T
    nw = n_local @ nmat.T  # the inverse-transpose keeps normals outward, also when mirroring
    ln = np.linalg.norm(nw, axis=1, keepdims=True)
    nw = np.where(ln > 1e-20, nw / np.maximum(ln, 1e-20), 0.0).astype(np.float32)
    # A mirroring matrix reverses every triangle's winding in world space: flip it back, or
    # the core would see the back of each face (no bounce light off it, a false "inside-out").
    flip = bool(np.linalg.det(lin) < 0)
    if role != "blocker" and inside_out(world, faces[:, [0, 2, 1]] if flip else faces):
        flip = not flip
        nw = -nw
        _warn(log, f"Object {name!r} is closed and all its normals face inwards: baked from outside, as "
                   "Cycles renders it (back faces shade with the flipped normal). Fix the mesh with "
                   "Mesh ▸ Normals ▸ Recalculate Outside, or open it if it is a room seen from inside")
    if need_albedo:
        albedo = vertex_albedo(ev, mesh, log)
    else:
        albedo = np.float32(0.0)
    store_on_mesh = (role == "receiver" and _mesh_exclusive(obj) and _same_topology(obj.data, mesh))
    if role == "receiver":
        why = render_mismatch(obj)
        if why:
            _warn(log, f"{name}: {why}; renders will not match the bake (set the same levels for "
                       "viewport and render)")
    v = len(local)
    return ObjectInput(
        name=name, role=role, positions=np.ascontiguousarray(world), faces=np.ascontiguousarray(faces),
        normals=np.ascontiguousarray(nw), albedo=albedo, local_positions=np.ascontiguousarray(local),
        matrix_world=mw, vertex_count=v, topology_hash=mesh_attributes.topology_hash(faces, v),
        store_on_mesh=store_on_mesh, flip_winding=flip)


def inside_out(positions, faces) -> bool:
    """A closed, consistently wound mesh whose faces all face inwards: the core's own test."""
    return meshprep.is_inside_out(positions, faces)


def _not_receivable(obj) -> str:
    """Why a non-mesh object named as a receiver cannot get a bake."""
    if obj.type in TYPE_LABEL:
        return (f"{obj.name!r} is a {TYPE_LABEL[obj.type]} object: curves, text, surfaces and metaballs "
                "only occlude (Object ▸ Convert ▸ Mesh to bake it)")
    if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
        return (f"{obj.name!r} is a collection instance: instances only occlude; bake the objects of "
                f"collection {obj.instance_collection.name!r} themselves")
    return f"{obj.name!r} is not a mesh object ({obj.type.lower()})"


def plan(view_layer, receivers=None, visible_set=None):
    """The validated ``[(obj, role)]`` of a bake; cheap (no mesh is read).

    Raises ``ValueError`` if nothing can be baked or a named receiver cannot be.
    ``receivers``: names that receive (overrides AUTO's "selected"); ``None`` = selection.
    """
    vis = render_visible_set(view_layer) if visible_set is None else visible_set
    if receivers is not None:
        names = {o.name for o in view_layer.objects}
        missing = [n for n in receivers if n not in names]
        if missing:
            raise ValueError("No such object in the view layer: " + ", ".join(sorted(missing)))
        objs = [view_layer.objects[n] for n in receivers]
        bad = [_not_receivable(o) for o in objs if o.type not in RECEIVER_TYPES]
        if bad:
            raise ValueError("Cannot bake: " + "; ".join(bad))
        unrendered = [f"{o.name!r} ({why})" for o in objs for why in [not_rendered_reason(o, view_layer, vis)] if why]
        if unrendered:
            raise ValueError("Cannot bake object(s) that do not render: " + "; ".join(unrendered))
    pairs = resolve_roles(view_layer, receivers, vis)
    if receivers is not None:
        ignored = set(receivers) - {o.name for o, r in pairs if r == "receiver"}
        if ignored:
            raise ValueError("Cannot bake object(s) whose PRT role is Ignore (or that are lit by a probe "
                             "volume): " + ", ".join(sorted(ignored)))
    if not any(role == "receiver" for _, role in pairs):
        raise ValueError("Nothing to bake: select a mesh object (or set an object's PRT role to Receiver)")
    return pairs


def _evaluated(view_layer):
    """The view layer's evaluated depsgraph (evaluated now: call again after changes)."""
    ctx = bpy.context
    if getattr(ctx, "view_layer", None) == view_layer:
        return ctx.evaluated_depsgraph_get()
    dg = view_layer.depsgraph
    dg.update()
    return dg


def _extract_or_skip(obj, role, depsgraph, log, need_albedo, interreflected):
    """:func:`extract_object` with the gather's error policy: a receiver's problem raises,
    an occluder's is a warning and the occluder is left out (None)."""
    try:
        inp = extract_object(obj, depsgraph, role, log, need_albedo=need_albedo)
    except ValueError:
        if role == "receiver":
            ev = obj.evaluated_get(depsgraph)
            if len(ev.data.vertices) == 0 and any(m.type == "NODES" for m in obj.modifiers):
                raise ValueError(
                    f"Object {obj.name!r}: its Geometry Nodes output has no mesh of its own, only "
                    "instances, and instances cannot receive a bake (add a Realize Instances node to "
                    "bake them)") from None
            raise
        if log is not None:
            log.warning(f"Skipped occluder {obj.name!r}: {sys.exc_info()[1]}")
        return None
    for note in ray_visibility_notes(obj, role, interreflected):
        _warn(log, f"{obj.name}: {note}")
    return inp


def gather_steps(view_layer, receivers=None, log=None, need_reflector_albedo=True, pairs=None,
                 depsgraph=None, interreflected=None):
    """The extraction as a generator, so a driver can show progress and cancel between objects.

    Yields ``(done, total, label)`` after each step — one per rendered mesh the viewport
    depsgraph has evaluated, then one for everything else (objects hidden in the viewport, and
    every instance: see :func:`render_visibility`, :func:`instance_inputs`). Its return value
    (``StopIteration.value``; ``inputs = yield from gather_steps(...)``) is the list of
    :class:`ObjectInput`. ``pairs``: a :func:`plan` already made (else it is made here).
    """
    vis = render_visible_set(view_layer)
    if pairs is None:
        pairs = plan(view_layer, receivers, vis)
    if interreflected is None:
        interreflected = need_reflector_albedo
    dg = depsgraph if depsgraph is not None else _evaluated(view_layer)
    direct = [(o, r) for o, r in pairs if o.evaluated_get(dg).is_evaluated]
    deferred = [(o, r) for o, r in pairs if not o.evaluated_get(dg).is_evaluated]
    total = len(direct) + 1
    inputs = []

    def need(role):
        return role == "receiver" or (role == "reflector" and need_reflector_albedo)

    for i, (obj, role) in enumerate(direct):
        test_pause("extract")
        if i:
            dg = _evaluated(view_layer)  # a modal driver lets the UI run between steps
        inp = _extract_or_skip(obj, role, dg, log, need(role), interreflected)
        if inp is not None:
            inputs.append(inp)
        yield (i + 1, total, obj.name)
    test_pause("extract")
    with render_visibility(view_layer) as changed:
        dg = _evaluated(view_layer) if (changed or direct) else dg
        for obj, role in deferred:
            inp = _extract_or_skip(obj, role, dg, log, need(role), interreflected)
            if inp is not None:
                inputs.append(inp)
        inputs.extend(instance_inputs(view_layer, dg, vis, log, need_reflector_albedo,
                                      used={i.name for i in inputs}))
    yield (total, total, "instances")
    return inputs


def gather(view_layer, depsgraph=None, receivers=None, log=None, need_reflector_albedo=True):
    """All bake inputs of a view layer at once (:func:`gather_steps` run to the end).
    Raises ``ValueError`` if nothing can be baked."""
    gen = gather_steps(view_layer, receivers=receivers, log=log, depsgraph=depsgraph,
                       need_reflector_albedo=need_reflector_albedo)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


# ---------------------------------------------------------------- instances
def _instance_role(instancer, source) -> str | None:
    """An instance's occluder role from its instancer's and its source object's PRT role and
    ray visibility (Cycles combines both objects' flags): None, "blocker" or "reflector".
    Instances never receive: their geometry is shared (the source's bake shows on them)."""
    roles = []
    for obj in {instancer.as_pointer(): instancer, source.as_pointer(): source}.values():
        role = getattr(getattr(obj, "prt", None), "role", "AUTO")
        if role == "IGNORE" or not getattr(obj, "visible_shadow", True):
            return None
        roles.append("blocker" if role == "BLOCKER" or not getattr(obj, "visible_diffuse", True) else "reflector")
    return "blocker" if "blocker" in roles else "reflector"


def _instance_geometry(ob, log, need_albedo):
    """Object-space arrays of an instance's mesh: positions, faces, normals (float64/int64),
    albedo or None; None when it has no faces. Inside-out closed meshes come back flipped."""
    mesh = ob.data
    local = read_positions(mesh).astype(np.float64)
    faces = read_triangles(mesh).astype(np.int64)
    if len(local) == 0 or len(faces) == 0 or not np.all(np.isfinite(local)):
        return None
    normals = read_vertex_normals(mesh).astype(np.float64)
    if inside_out(local, faces):
        faces, normals = faces[:, [0, 2, 1]], -normals
    albedo = vertex_albedo(ob, mesh, log) if need_albedo else None
    return local, faces, normals, albedo


def instance_inputs(view_layer, depsgraph, visible_set, log=None, need_albedo=True, used=()):
    """Occluder inputs for every rendered instance of the depsgraph, merged per instancer.

    Covers collection instances, Geometry Nodes instances (Instance on Points, ...), particle
    instances, and the mesh that a curve, text, surface or metaball evaluates to. Each becomes
    part of one world-space occluder mesh named ``"<instancer> (instances)"`` (for a curve or text
    object's own geometry: the object's name), with role "reflector" or "blocker"
    (:func:`_instance_role`). Instances cannot receive: their mesh is shared with the source.
    """
    groups = {}  # (instancer pointer, role) -> group dict
    cache = {}
    used = set(used)
    for inst in depsgraph.object_instances:
        if not inst.is_instance:
            continue
        ob = inst.object
        if ob.type != "MESH" or ob.data is None:
            continue
        source = ob.original
        parent = inst.parent.original if inst.parent is not None else source
        if parent.hide_render or parent.as_pointer() not in visible_set:
            continue
        if inst.parent is not None and inst.parent.instance_type == "COLLECTION" and source.hide_render:
            continue  # a collection instance shows only the members that render themselves
        role = _instance_role(parent, source)
        if role is None:
            continue
        albedo_needed = need_albedo and role == "reflector"
        key = (ob.data.as_pointer(), source.as_pointer(), albedo_needed)
        if key not in cache:
            cache[key] = _instance_geometry(ob, log, albedo_needed)
        geo = cache[key]
        if geo is None:
            continue
        mw = np.array(inst.matrix_world, dtype=np.float64)
        lin, tr = mw[:3, :3], mw[:3, 3]
        det = float(np.linalg.det(lin))
        if abs(det) < 1e-30:
            continue
        local, faces, normals, albedo = geo
        gkey = (parent.as_pointer(), role)
        g = groups.get(gkey)
        if g is None:
            own = source == parent and parent.type != "MESH"
            base = parent.name if own else f"{parent.name} (instances)"
            name, k = base, 1
            while name in used:
                k += 1
                name = f"{base} {k}"
            used.add(name)
            g = groups[gkey] = {"name": name, "role": role, "parent": parent, "pos": [], "faces": [],
                                "normals": [], "albedo": [], "count": 0, "verts": 0, "own": own}
        world = local @ lin.T + tr
        nw = normals @ np.linalg.inv(lin)
        ln = np.linalg.norm(nw, axis=1, keepdims=True)
        nw = np.where(ln > 1e-20, nw / np.maximum(ln, 1e-20), 0.0)
        g["pos"].append(world.astype(np.float32))
        g["faces"].append((faces[:, [0, 2, 1]] if det < 0 else faces) + g["verts"])
        g["normals"].append(nw.astype(np.float32))
        if albedo_needed:
            g["albedo"].append(albedo)
        g["count"] += 1
        g["verts"] += len(local)
    out = []
    for g in groups.values():
        pos = np.ascontiguousarray(np.concatenate(g["pos"]))
        if not np.all(np.isfinite(pos)):
            _warn(log, f"Skipped occluder {g['name']!r}: NaN or infinite coordinates")
            continue
        faces = np.ascontiguousarray(np.concatenate(g["faces"]).astype(np.int32))
        albedo = (np.ascontiguousarray(np.concatenate(g["albedo"]), dtype=np.float32) if g["albedo"]
                  else np.float32(DEFAULT_ALBEDO if g["role"] == "reflector" else 0.0))
        v = len(pos)
        out.append(ObjectInput(
            name=g["name"], role=g["role"], positions=pos, faces=faces,
            normals=np.ascontiguousarray(np.concatenate(g["normals"])), albedo=albedo, local_positions=pos,
            matrix_world=np.eye(4), vertex_count=v, topology_hash="", store_on_mesh=False))
        parent = g["parent"]
        if g["own"]:
            what = (f"{TYPE_LABEL.get(parent.type, parent.type.lower())} object {parent.name!r} occludes as a "
                    f"{g['role']} ({len(faces)} triangles); only meshes can receive a bake")
        else:
            what = (f"{g['count']} instance(s) from {parent.name!r} occlude as {g['role']}s "
                    f"({len(faces)} triangles); instances cannot receive a bake")
        if log is not None:
            log.info(what)
    return out


# ---------------------------------------------------------------- albedo
_SRGB_NAMES = {"srgb", "srgb 2.1", "srgb display"}
_LINEAR_HINTS = ("linear", "non-color", "acescg", "aces2065", "xyz", "raw", "data")




def bpy_version():
    return tuple(bpy.app.version)


def material_albedo_source(mat):
    """How to get ``mat``'s base colour: one of
    ``("const", rgb)``, ``("attr", name)``, ``("image", image, uv_name)``, ``("fallback", why)``.
    """
    if mat is None:
        return ("none", (DEFAULT_ALBEDO,) * 3)
    tree = mat.node_tree
    # Blender 5 always shades with the node tree (use_nodes is deprecated); 4.x may not.
    if tree is None or (bpy_version() < (5, 0) and not mat.use_nodes):
        return ("const", tuple(mat.diffuse_color[:3]))
    out = nodes.active_output(tree, "ShaderNodeOutputMaterial")
    if out is None:
        return ("fallback", "it has no Material Output node")
    bsdf, _ = nodes.linked_from(out.inputs.get("Surface"))
    if bsdf is None:
        return ("fallback", "nothing is connected to the Material Output's Surface")
    if bsdf.type == "BSDF_PRINCIPLED":
        sock = bsdf.inputs.get("Base Color")
    elif bsdf.type == "BSDF_DIFFUSE":
        sock = bsdf.inputs.get("Color")
    else:
        return ("fallback", f"its surface shader is {bsdf.bl_label!r} (supported: Principled BSDF, Diffuse BSDF)")
    if sock is None:
        return ("fallback", "its BSDF has no base colour input")
    if not sock.is_linked:
        return ("const", tuple(sock.default_value[:3]))
    src, _ = nodes.linked_from(sock)
    if src is None:
        return ("const", tuple(sock.default_value[:3]))
    if src.type == "VERTEX_COLOR":
        return ("attr", src.layer_name)
    if src.type == "ATTRIBUTE" and src.attribute_type == "GEOMETRY":
        return ("attr", src.attribute_name)
    if src.type == "TEX_IMAGE":
        if src.image is None:
            return ("fallback", "its Image Texture node has no image")
        uv_name = ""
        vec, _ = nodes.linked_from(src.inputs.get("Vector"))
        if vec is not None:
            if vec.type == "UVMAP":
                uv_name = vec.uv_map
            else:
                return ("image", src.image, None, f"the Image Texture's vector input comes from "
                        f"{vec.bl_label!r}; sampled with the default UV map instead")
        return ("image", src.image, uv_name)
    return ("fallback", f"its base colour comes from a {src.bl_label!r} node "
            "(supported: Color Attribute, Attribute, Image Texture)")


def _attr_corner_values(mesh, name, corner_verts, corner_poly):
    cols = mesh.color_attributes
    if not name:
        name = cols.default_color_name or cols.active_color_name
        if not name:
            return None, "no colour attribute exists (default colour attribute is empty)"
    attr = mesh.attributes.get(name)
    if attr is None:
        return None, f"attribute {name!r} does not exist on the evaluated mesh"
    n = len(attr.data)
    if attr.data_type in {"FLOAT_COLOR", "BYTE_COLOR"}:
        vals = _read(attr.data, "color", n, 4, np.float32)[:, :3]
    elif attr.data_type == "FLOAT_VECTOR":
        vals = _read(attr.data, "vector", n, 3, np.float32)
    elif attr.data_type == "FLOAT":
        vals = np.repeat(_read(attr.data, "value", n, 1, np.float32)[:, None], 3, axis=1)
    else:
        return None, f"attribute {name!r} has unsupported type {attr.data_type}"
    if attr.domain == "CORNER":
        return vals, None
    if attr.domain == "POINT":
        return vals[corner_verts], None
    if attr.domain == "FACE":
        return vals[corner_poly], None
    return None, f"attribute {name!r} is on the {attr.domain} domain"


def image_pixels_linear(image, log=None):
    """``(H, W, 3) float32`` linear pixels of ``image`` (row 0 = bottom, Blender's layout)."""
    w, h = image.size[:2]
    if w == 0 or h == 0:
        return None, f"image {image.name!r} has no pixel data (missing file?)"
    ch = image.channels
    buf = np.empty(w * h * ch, dtype=np.float32)
    image.pixels.foreach_get(buf)
    px = buf.reshape(h, w, ch)
    if ch >= 3:
        rgb = px[:, :, :3]
    else:
        rgb = np.repeat(px[:, :, :1], 3, axis=2)
    note = None
    if not image.is_float:
        cs = image.colorspace_settings.name.lower()
        if cs in _SRGB_NAMES or cs.startswith("srgb"):
            rgb = srgb_to_linear(rgb)
        elif any(k in cs for k in _LINEAR_HINTS):
            pass
        else:
            rgb = srgb_to_linear(rgb)
            note = (f"image {image.name!r} uses colour space {image.colorspace_settings.name!r}; "
                    "treated as sRGB")
    return np.ascontiguousarray(rgb, dtype=np.float32), note


def sample_bilinear(rgb, uv):
    """Bilinear, repeat-wrapped lookup of ``(H, W, 3)`` at ``(N, 2)`` UVs (v up)."""
    h, w = rgb.shape[:2]
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = np.mod(uv[:, 1], 1.0) * h - 0.5
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[:, None].astype(np.float32)
    fy = (y - y0)[:, None].astype(np.float32)
    x0m, x1m = np.mod(x0, w), np.mod(x0 + 1, w)
    y0m, y1m = np.mod(y0, h), np.mod(y0 + 1, h)
    top = rgb[y0m, x0m] * (1 - fx) + rgb[y0m, x1m] * fx
    bot = rgb[y1m, x0m] * (1 - fx) + rgb[y1m, x1m] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def vertex_albedo(ev_obj, mesh, log=None) -> np.ndarray:
    """Per-vertex linear albedo ``(V, 3) float32`` in [0, 1], averaged over corners."""
    v = len(mesh.vertices)
    n_loops = len(mesh.loops)
    n_poly = len(mesh.polygons)
    corner_verts = read_corner_verts(mesh)
    mat_idx = _read(mesh.polygons, "material_index", n_poly, 1, np.int32)
    loop_total = _read(mesh.polygons, "loop_total", n_poly, 1, np.int32)
    corner_poly = np.repeat(np.arange(n_poly, dtype=np.int64), loop_total)
    corner_mat = mat_idx[corner_poly] if n_loops else np.zeros(0, np.int32)
    slots = ev_obj.material_slots
    corner_col = np.full((n_loops, 3), DEFAULT_ALBEDO, dtype=np.float32)
    name = ev_obj.name
    used = np.unique(corner_mat) if n_loops else []
    image_cache = {}
    for mi in used:
        mi = int(mi)
        mat = slots[mi].material if 0 <= mi < len(slots) else None
        sel = corner_mat == mi
        src = material_albedo_source(mat)
        kind = src[0]
        label = f"Object {name!r}, material {mat.name!r}" if mat is not None else f"Object {name!r}"
        if kind == "none":
            if log is not None and len(slots) == 0:
                log.info(f"{label} has no material: albedo {DEFAULT_ALBEDO} (Blender's default grey)")
            continue
        if kind == "const":
            corner_col[sel] = np.asarray(src[1], dtype=np.float32)
            continue
        if kind == "attr":
            vals, why = _attr_corner_values(mesh, src[1], corner_verts, corner_poly)
            if vals is None:
                _warn(log, f"{label}: colour attribute not usable ({why}); albedo {DEFAULT_ALBEDO} used")
            else:
                corner_col[sel] = vals[sel]
            continue
        if kind == "image":
            image, uv_name = src[1], src[2]
            if len(src) > 3:
                _warn(log, f"{label}: {src[3]}")
            uv_layer = mesh.uv_layers.get(uv_name) if uv_name else (
                mesh.uv_layers.active if mesh.uv_layers.active is not None else None)
            if uv_layer is None:
                for layer in mesh.uv_layers:
                    if layer.active_render:
                        uv_layer = layer
            if uv_layer is None:
                _warn(log, f"{label}: image texture but no UV map{f' {uv_name!r}' if uv_name else ''}; "
                      f"albedo {DEFAULT_ALBEDO} used")
                continue
            if image.name not in image_cache:
                image_cache[image.name] = image_pixels_linear(image, log)
            rgb, note = image_cache[image.name]
            if rgb is None:
                _warn(log, f"{label}: {note}; albedo {DEFAULT_ALBEDO} used")
                continue
            if note:
                _warn(log, f"{label}: {note}")
            if hasattr(uv_layer, "uv"):
                uv = _read(uv_layer.uv, "vector", n_loops, 2, np.float32)
            else:
                uv = _read(uv_layer.data, "uv", n_loops, 2, np.float32)
            corner_col[sel] = sample_bilinear(rgb, uv[sel])
            continue
        _warn(log, f"{label}: cannot read a base colour because {src[1]}; "
              f"constant albedo {DEFAULT_ALBEDO} used")
    # average corners → vertices
    out = np.empty((v, 3), dtype=np.float32)
    count = np.bincount(corner_verts, minlength=v).astype(np.float64)
    for c in range(3):
        s = np.bincount(corner_verts, weights=corner_col[:, c], minlength=v)
        out[:, c] = np.where(count > 0, s / np.maximum(count, 1), DEFAULT_ALBEDO)
    np.clip(out, 0.0, 1.0, out=out)
    return out


def _warn(log, msg):
    if log is not None:
        log.warning(msg)
