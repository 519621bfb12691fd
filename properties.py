"""Settings stored in the .blend: ``Scene.prt`` and ``Object.prt``."""

import bpy

from .bridge import world
from .prt_addon import adaptive, auto, methods, raytrace

#: Ray backend choices, shared by the scene setting and the preferences.
BACKEND_ITEMS = [
    ("AUTO", "Auto", "Embree when installed, otherwise Blender's BVH"),
    ("EMBREE", "Embree", "Intel Embree through the embreex package (fast, multi-threaded)"),
    ("BVH", "Blender BVH", "mathutils.bvhtree: always available, slower"),
]


#: The items the callback returned last, and every list it returned before: Blender keeps
#: pointers to their strings, so none may be freed while the add-on runs.
_METHOD_ITEMS: list = []
_RETURNED: list = []


def _method_items(_self=None, _context=None) -> list:
    """Auto, then every registered transfer method (the engine's registry decides the list, also
    for methods another add-on registers later).

    Each item carries its method's ``enum_number``, which .blend files store: numbers never
    change, so adding or reordering methods keeps every saved choice.
    """
    items = [("AUTO", "Auto", "Per object, only what the scene needs, chosen by a short pilot", 0)]
    items += [(m.name, m.label, m.description, m.enum_number) for m in methods.items()]
    if items != _METHOD_ITEMS:  # a method registered or removed since
        _RETURNED.append(list(_METHOD_ITEMS))
        _METHOD_ITEMS[:] = items
    return _METHOD_ITEMS


class PRT_PG_scene(bpy.types.PropertyGroup):
    """Scene-wide PRT settings."""

    ray_backend: bpy.props.EnumProperty(
        name="Ray Backend",
        description="Ray casting engine used for baking; Auto follows the add-on preferences",
        items=BACKEND_ITEMS,
        default="AUTO",
    )
    bake_method: bpy.props.EnumProperty(
        name="Bake Type",
        description="What the bake captures: Auto chooses per object, or one transfer method for all",
        items=_method_items,
        default=0,  # Auto (a callback's items take the default as a number)
    )
    bake_target: bpy.props.FloatProperty(
        name="Error Target",
        description="Relative error the automatic choices aim at (lmax, samples, and mode in Auto)",
        default=auto.DEFAULT_TARGET,
        min=0.001,
        max=0.5,
        subtype="FACTOR",
        precision=3,
    )
    bake_target_percent: bpy.props.FloatProperty(
        name="Error Target",
        description="Relative error the automatic choices aim at (detail, rays, and the bake type in Auto)",
        subtype="PERCENTAGE",
        min=0.1,
        max=50.0,
        precision=1,
        get=lambda self: 100.0 * self.bake_target,
        set=lambda self, value: setattr(self, "bake_target", value / 100.0),
        options=set(),
    )
    active_mesh_index: bpy.props.IntProperty(
        name="Active Mesh",
        description="The row the Display panel's list shows the status of",
        options={"HIDDEN"},
    )
    bake_shadows: bpy.props.EnumProperty(
        name="Shadows",
        description="How Auto bakes shadows: as the lighting needs, always smooth, or always sharp",
        items=[
            ("AUTO", "Auto", "Sharp where the lighting has a sun or a lamp, smooth where it is soft"),
            ("SMOOTH", "Smooth", "Soft shadows (spherical harmonics), the least storage"),
            ("SHARP", "Sharp", "Sharp shadows that turn with the HDRI (visibility on a cube grid)"),
        ],
        default="AUTO",
    )
    bake_refine_sources: bpy.props.EnumProperty(
        name="Refine Bounce Sources",
        description=(
            "For interreflection, split occluders much coarser than the object they light (bounced light"
            " is interpolated from their vertices); only for the bake, no mesh changes"
        ),
        items=[
            ("AUTO", "Auto", "Split when a small pilot says it changes the lighting at the error target"),
            ("ON", "On", "Always split coarse bounce sources"),
            ("OFF", "Off", "Never split; name them in a warning"),
        ],
        default="AUTO",
    )
    bake_adaptive: bpy.props.EnumProperty(
        name="Adaptive Detail",
        description=(
            "Add vertices where shadows and light change across an object's faces (a companion mesh for"
            " the bake; the object's mesh is untouched), within each object's Detail Budget"
        ),
        items=[
            ("AUTO", "Auto", "Where a short pilot finds that the faces' corners miss the light between them"),
            ("ON", "On", "Refine every baked object to the error target, no pilot"),
            ("OFF", "Off", "Transfer at the object's own vertices only"),
        ],
        default="AUTO",
    )
    bake_auto_lmax: bpy.props.BoolProperty(
        name="Auto Detail",
        description="Choose the lighting detail (spherical-harmonic bands) from the World's HDRI at the error target",
        default=True,
    )
    bake_auto_samples: bpy.props.BoolProperty(
        name="Auto Rays",
        description="Choose the rays per vertex by a convergence test at the error target",
        default=True,
    )
    bake_lmax: bpy.props.IntProperty(
        name="Lighting Detail",
        description=(
            "Highest spherical-harmonic band the transfer keeps: 2 is soft, 8 and more sharper; storage grows"
            " with its square"
        ),
        default=4,
        min=0,
        max=30,
    )
    bake_samples: bpy.props.IntProperty(
        name="Rays", description="Rays per vertex", default=1024, min=1, soft_max=16384
    )
    bake_bounces: bpy.props.IntProperty(
        name="Bounces",
        description=(
            "Interreflection bounces; 0 adds bounces while each adds more than half the error target of the"
            " light (1% at the default 2%)"
        ),
        default=0,
        min=0,
        max=16,
    )
    display_view_transform: bpy.props.BoolProperty(
        name="View Transform",
        description=(
            "Show relit objects through the scene's colour management (view transform, look, exposure),"
            " as a render of the scene looks; off shows clamped linear radiance"
        ),
        default=True,
    )
    display_background: bpy.props.EnumProperty(
        name="Background",
        description="Draw the environment behind the scene in PRT renders and the viewport",
        items=[
            ("NONE", "None", "No background"),
            ("MAP", "Map", "The environment map itself"),
            ("SH", "SH", "Its spherical-harmonics reconstruction: shows the band limit and any ringing"),
        ],
        default="MAP",
    )
    render_samples: bpy.props.IntProperty(
        name="Anti-Aliasing",
        description=(
            "Samples a pixel side in PRT renders (F12, Render Animation, api.render): each pixel is the"
            " mean of an n x n grid over it, as Cycles averages its samples over the pixel (n x n times the"
            " drawing); 1 draws one sample a pixel"
        ),
        default=2,
        min=1,
        max=4,
    )
    env_rotation: bpy.props.FloatProperty(
        name="Rotation",
        description="Environment rotation about Z; kept in the World's Mapping node, so renders agree",
        subtype="ANGLE",
        get=lambda self: _get_rotation(self),
        set=lambda self, value: _set_rotation(self, value),
    )
    env_rotation_fallback: bpy.props.FloatProperty(options={"HIDDEN"})


def _get_rotation(settings) -> float:
    value = world.mapping_rotation(settings.id_data)
    return value if value is not None else settings.env_rotation_fallback


def _set_rotation(settings, value) -> None:
    if not world.set_mapping_rotation(settings.id_data, value):
        settings.env_rotation_fallback = value


class PRT_PG_object(bpy.types.PropertyGroup):
    """Per-object PRT settings and the record of the last bake (written by the bake)."""

    use_prt: bpy.props.BoolProperty(
        name="Use PRT",
        description="Include this object in PRT bakes and PRT drawing",
        default=True,
    )
    is_baked: bpy.props.BoolProperty(name="Baked", description="The object has PRT transfer", default=False)
    bake_record: bpy.props.StringProperty(
        name="Bake Record",
        description="What the last bake did (JSON, with a schema version; bridge/storage.py)",
        options={"HIDDEN"},
    )
    transfer_mesh: bpy.props.PointerProperty(
        name="Transfer Mesh",
        type=bpy.types.Mesh,
        description="Companion mesh holding the transfer when it cannot live on the object's own mesh",
    )
    use_detail: bpy.props.BoolProperty(
        name="Adaptive Detail",
        description=(
            "Let bakes add vertices to this object where its shadows and light change across its faces"
            " (on a companion mesh; this mesh is untouched)"
        ),
        default=True,
    )
    detail_budget: bpy.props.IntProperty(
        name="Detail Budget",
        description=(
            "Vertices a bake may add to this object (Adaptive Detail); 0 shares the bake's pool:"
            f" 1/{adaptive.POOL_SHARE} of the baked objects' vertices (at least {adaptive.DEFAULT_BUDGET},"
            f" {max(methods.get(n).detail_pool for n in methods.names())} with glossy reflections),"
            " given where their light varies most"
        ),
        default=0,
        min=0,
        soft_max=1 << 20,
    )
    smallest_edge: bpy.props.FloatProperty(
        name="Smallest Edge",
        description="Adaptive Detail splits edges down to this length; 0 chooses 1/512 of the object's size",
        default=0.0,
        min=0.0,
        subtype="DISTANCE",
        precision=4,
    )
    base_color_image: bpy.props.PointerProperty(
        name="Baked Base Color",
        type=bpy.types.Image,
        description="Its Base Color baked by Cycles where the materials use procedural textures or groups",
    )
    base_color_signature: bpy.props.StringProperty(options={"HIDDEN"})
    base_color_uv: bpy.props.StringProperty(options={"HIDDEN"})
    bake_serial: bpy.props.IntProperty(
        name="Bake Serial", description="Counts bakes (the viewport rebuilds on change)", options={"HIDDEN"}
    )


class PRT_AP_preferences(bpy.types.AddonPreferences):
    """Add-on preferences: defaults for baking"""

    bl_idname = __package__

    default_backend: bpy.props.EnumProperty(
        name="Default Ray Backend",
        description="Backend used when a scene's Ray Backend is Auto",
        items=BACKEND_ITEMS,
        default="AUTO",
    )
    threads: bpy.props.IntProperty(
        name="Bake Threads",
        description="Worker threads for Embree bakes; 0 uses every core",
        default=0,
        min=0,
        max=256,
    )

    bounce_memory: bpy.props.IntProperty(
        name="Bounce Memory (MB)",
        description=(
            "Memory an interreflected bake may use beyond the transfer it stores; 0 keeps the bake"
            " within about twice the stored transfer. More makes bakes of large meshes faster"
        ),
        default=0,
        min=0,
        soft_max=65536,
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "default_backend")
        layout.prop(self, "threads")
        layout.prop(self, "bounce_memory")
        layout.label(text=raytrace.describe_backend("AUTO"), icon="INFO")
        if context.scene is not None and hasattr(context.scene, "prt"):
            layout.prop(context.scene.prt, "ray_backend", text="This Scene's Ray Backend")
        row = layout.row()
        row.operator("prt.system_info", icon="QUESTION")
        row.operator("prt.render_preview", icon="RENDER_STILL")


def preferences():
    """The add-on's preferences, or None when it is not enabled through Blender's add-on system."""
    addon = bpy.context.preferences.addons.get(__package__)
    return addon.preferences if addon is not None else None


def bounce_memory(prefs) -> int:
    """The Bounce Memory preference in bytes (0: automatic, also without preferences)."""
    return int(prefs.bounce_memory) * 2**20 if prefs is not None else 0


_classes = (PRT_AP_preferences, PRT_PG_scene, PRT_PG_object)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)

#: Scene settings renamed since files were saved with them: old name -> new (the numbers they
#: store are the same, so the choice carries over).
RENAMED = {"bake_mode": "bake_method", "bake_basis": "bake_shadows"}


@bpy.app.handlers.persistent
def upgrade_settings(*_args) -> None:
    """Carry settings stored under their old names (:data:`RENAMED`) to the new ones."""
    for scene in bpy.data.scenes:
        if scene.library is not None:
            continue
        settings = scene.prt
        for old, new in RENAMED.items():
            if old in settings.keys():
                if new not in settings.keys():
                    settings[new] = settings[old]
                del settings[old]


def register():
    _register_classes()
    bpy.types.Scene.prt = bpy.props.PointerProperty(type=PRT_PG_scene)
    bpy.types.Object.prt = bpy.props.PointerProperty(type=PRT_PG_object)
    if upgrade_settings not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(upgrade_settings)
    bpy.types.View3DShading.prt_relight = bpy.props.BoolProperty(
        name="PRT Relighting",
        description="Draw baked objects relit under the HDRI in this 3D view (Solid and Material Preview)",
        default=True,
    )


def unregister():
    while upgrade_settings in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(upgrade_settings)
    del bpy.types.View3DShading.prt_relight
    del bpy.types.Object.prt
    del bpy.types.Scene.prt
    _unregister_classes()


def requested_backend(scene) -> str:
    """The backend a bake in ``scene`` asks for: the scene setting, or the preferences' for Auto."""
    prefs = preferences()
    if scene.prt.ray_backend == "AUTO" and prefs is not None:
        return prefs.default_backend
    return scene.prt.ray_backend


#: The Refine Bounce Sources setting as a bake request's ``refine``.
_REFINE = {"AUTO": "AUTO", "ON": True, "OFF": False}
#: The Adaptive Detail setting as a bake request's ``adaptive``.
_ADAPTIVE = {"AUTO": "AUTO", "ON": True, "OFF": False}


def object_limits(obj) -> adaptive.Limits:
    """An object's Adaptive Detail, Detail Budget and Smallest Edge as the bake's refinement
    limits (a budget of 0 is automatic; no detail is a budget of none)."""
    settings = obj.prt
    budget = 0 if not settings.use_detail else (int(settings.detail_budget) or None)
    return adaptive.Limits(budget, float(settings.smallest_edge))


def bake_settings(scene) -> dict:
    """The scene's bake settings (the Bake panel) as ``api.bake``'s keyword arguments; Threads
    and Bounce Memory come from the preferences there."""
    settings = scene.prt
    method = settings.bake_method or "AUTO"  # '' where a stored method's add-on is gone
    bounces = method == "AUTO" or methods.get(method).interreflects  # else the setting is hidden
    return {
        "method": method,
        "lmax": None if settings.bake_auto_lmax else settings.bake_lmax,
        "samples": None if settings.bake_auto_samples else settings.bake_samples,
        "bounces": settings.bake_bounces if bounces else 0,
        "target": settings.bake_target,
        "refine": _REFINE[settings.bake_refine_sources],
        "shadows": settings.bake_shadows,
        "adaptive": _ADAPTIVE[settings.bake_adaptive],
        "backend": requested_backend(scene),
    }
