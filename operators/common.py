"""Poll checks and helpers shared by the operators (node_wrangler's ``utils`` idea): each
check sets ``poll_message_set`` so the user sees why a button is grey."""
from ..addon import modal, scene_state

SCOPE_ITEMS = (
    ("AUTO", "Auto", "The selected baked objects, or every baked object when none is selected"),
    ("SELECTED", "Selected", "The selected baked objects"),
    ("ALL", "All", "Every baked object of the scene"),
)


def poll_idle_object_mode(cls, context, verb: str) -> bool:
    """No PRT job is running and the context is in Object Mode."""
    if modal.active_runner() is not None:
        cls.poll_message_set("A PRT bake is already running (Esc cancels it)")
        return False
    if context.mode != "OBJECT":
        cls.poll_message_set(f"Switch to Object Mode to {verb}")
        return False
    return True


def poll_scene_has_bake(cls, context, kind: str | None = None) -> bool:
    """Some object of the scene has a PRT bake of its own (of ``kind``): a scene-level fact
    kept by :mod:`addon.scene_state`, no object is looked at on a redraw."""
    if context.scene is None or not scene_state.has_bake(context.scene, kind):
        cls.poll_message_set("No object in the scene has a PRT bake")
        return False
    return True


def targets(context, scope, predicate):
    """Objects an operator with a ``scope`` property acts on."""
    scene_objs = [o for o in context.scene.objects if predicate(o)]
    selected = [o for o in scene_objs if o.select_get()]
    if scope == "SELECTED" or (scope == "AUTO" and selected):
        return selected
    return scene_objs


def summarize(names, limit: int = 4) -> str:
    """``"A, B, C, D and 8 more"``: a long object list summarised for messages and panels."""
    names = list(names)
    if len(names) <= limit + 1:
        return ", ".join(names)
    return ", ".join(names[:limit]) + f" and {len(names) - limit} more"


report_log = modal.report_log   # the one log replay (addon/modal.py)
