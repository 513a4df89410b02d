"""PRT Baker Blender extension entry point.

Kept thin on purpose: no top-level ``import bpy`` so that plain pytest can import the
``core`` package from this checkout, and so registration stays lazy.
"""

# The add-on's module name (``bl_ext.<repo>.prt_baker`` when installed as an extension).
# AddonPreferences.bl_idname must equal it; sub-packages import this one constant.
ADDON_ID = __package__ or __name__


def register():
    from .addon import registration

    registration.register()


def unregister():
    from .addon import registration

    registration.unregister()


def __getattr__(name):
    """glTF-Blender-IO looks for these on every enabled add-on (addon/gltf_user_extension.py);
    imported on first use so this module stays free of bpy."""
    if name in ("glTF2ExportUserExtension", "draw_export"):
        from .addon import gltf_user_extension

        return getattr(gltf_user_extension, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
