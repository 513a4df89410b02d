"""Draw helpers shared by the PRT panels (draw only: no computation, no evaluation, and no
loop over the scene's objects: panels redraw constantly, scenes have thousands of objects)."""
import json
import textwrap

from ..addon import products, runner
from ..core import packing

WRAP = 48          # characters per label line for long messages (the sidebar is narrow)


def wrapped_labels(layout, text: str, icon: str = "NONE", width: int = WRAP):
    """``text`` as several labels (first with ``icon``), so a long message is not cut off."""
    lines = textwrap.wrap(text, width) or [""]
    for i, line in enumerate(lines):
        layout.label(text=line, icon=icon if i == 0 else "BLANK1")


def storage_text(order: int) -> tuple[str, str]:
    """Two lines saying what a bake of ``order`` stores per vertex."""
    n2 = order * order
    k = packing.attributes_count(order)
    return (f"{n2} SH coefficients × 3 colours = {3 * n2} values per vertex",
            f"stored in {k} colour attributes of 4 values each")


def draw_progress(layout, context) -> bool:
    """Progress bar of the running UI bake; True when a bake is running."""
    prog = getattr(context.window_manager, "prt_progress", None)
    if prog is None or not prog.running:
        return False
    col = layout.column(align=True)
    col.progress(factor=prog.fraction, type="BAR", text=prog.text or "Baking…")
    col.label(text="Esc cancels (nothing is changed)", icon="INFO")
    return True


def draw_settings(layout, scene):
    s = scene.prt
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(s, "mode")
    col.prop(s, "order")
    col.prop(s, "samples")
    sub = col.column()
    sub.active = s.mode == "INTERREFLECTED"
    sub.prop(s, "bounces")
    problem = runner.settings_problem(scene, products.get("sh_transfer"))
    if problem:
        wrapped_labels(col, problem, icon="ERROR")
    col.prop(s, "sampling")
    col.prop(s, "seed")
    sub = layout.column(align=True)
    for i, line in enumerate(storage_text(s.order)):
        sub.label(text=line, icon="INFO" if i == 0 else "BLANK1")


def draw_bake_buttons(layout, context):
    running = draw_progress(layout, context)
    row = layout.row(align=True)
    row.scale_y = 1.3
    row.enabled = not running
    row.operator("prt.bake_transfer", icon="RENDER_STILL")
    row.operator("prt.clear", text="", icon="TRASH")
    if not running and getattr(context, "active_object", None) is None and not context.selected_objects:
        layout.label(text="Nothing selected: bakes the objects whose role is Receiver", icon="INFO")
    row = layout.row(align=True)
    row.enabled = not running
    row.operator("prt.fit_ldprt", icon="NORMALS_VERTEX_FACE")   # LDPRT lobes from the transfer
    row.operator("prt.bake_texels", icon="TEXTURE")             # into images over a UV map (F9: options)
    if not running:
        draw_bake_report(layout, context)


def draw_bake_report(layout, context):
    """The last bake of this session (``window_manager.prt_progress.report``, JSON written by
    the bake operator): counts, time, speed, ray backend, warnings."""
    prog = getattr(context.window_manager, "prt_progress", None)
    text = getattr(prog, "report", "") if prog is not None else ""
    if not text:
        return
    try:
        rep = json.loads(text)
    except ValueError:
        return
    box = layout.box()
    col = box.column(align=True)
    col.label(text=f"Last bake: {rep.get('objects', 0)} object(s), {rep.get('vertices', 0):,} vertices",
              icon="RENDER_RESULT")
    if rep.get("names"):
        wrapped_labels(col, rep["names"], icon="BLANK1")
    rate = rep.get("rays_per_s") or 0.0
    col.label(text=f"{rep.get('seconds', 0.0):.1f} s, {rep.get('rays', 0) / 1e6:.1f} M rays, "
                   f"{rate / 1e6:.1f} M rays/s ({rep.get('backend', '?')})", icon="BLANK1")
    for w in rep.get("warnings", ()):
        wrapped_labels(col, w, icon="ERROR")


def draw_object_status(layout, obj):
    """The active mesh's role and the status of every product baked on it (transfer with its
    LDPRT lobes, texel images), or why it is not baked."""
    if obj is None or obj.type != "MESH":
        layout.label(text="No active mesh object")
        return
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(obj.prt, "role")
    baked = [k for k in products.baked_kinds(obj) if k != "ldprt"]  # LDPRT: shown with its transfer
    if not baked:
        st = products.status(obj)
        col.label(text=st.text, icon="DOT")
        for line in st.details:
            col.label(text=line, icon="INFO")
        return
    for kind in baked:
        st = products.status(obj, kind)
        if st.stale:
            box = layout.box()
            box.label(text="Bake is stale: re-bake" if kind == products.DEFAULT_KIND
                      else f"{products.get(kind).label} is stale: re-bake", icon="ERROR")
            box.label(text=st.stale)
        else:
            layout.label(text=st.text, icon="CHECKMARK")
        col = layout.column(align=True)
        for line in st.details:
            col.label(text=line)
        if kind == products.DEFAULT_KIND:
            lst = products.status(obj, "ldprt")            # LDPRT lobes fitted to the transfer
            if lst.baked:
                layout.label(text=("LDPRT stale: " + lst.stale) if lst.stale else "LDPRT " + lst.text[len("Baked: "):],
                             icon="ERROR" if lst.stale else "NORMALS_VERTEX_FACE")
