"""Settings stored in the .blend: ``Scene.prt`` and ``Object.prt``."""

import bpy

from .prt_addon import raytrace


class PRT_PG_scene(bpy.types.PropertyGroup):
    """Scene-wide PRT settings."""

    ray_backend: bpy.props.EnumProperty(
        name="Ray Backend",
        description="Ray casting engine used for baking",
        items=[
            ("AUTO", "Auto", "Embree when installed, otherwise Blender's BVH"),
            ("EMBREE", "Embree", "Intel Embree through the embreex package (fast, multi-threaded)"),
            ("BVH", "Blender BVH", "mathutils.bvhtree: always available, slower"),
        ],
        default="AUTO",
    )
    exposure: bpy.props.FloatProperty(
        name="Exposure",
        description="Exposure of PRT-drawn images in stops",
        default=0.0,
        soft_min=-10.0,
        soft_max=10.0,
    )


class PRT_PG_object(bpy.types.PropertyGroup):
    """Per-object PRT settings."""

    use_prt: bpy.props.BoolProperty(
        name="Use PRT",
        description="Include this object in PRT bakes and PRT drawing",
        default=True,
    )


_classes = (PRT_PG_scene, PRT_PG_object)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bpy.types.Scene.prt = bpy.props.PointerProperty(type=PRT_PG_scene)
    bpy.types.Object.prt = bpy.props.PointerProperty(type=PRT_PG_object)


def unregister():
    del bpy.types.Object.prt
    del bpy.types.Scene.prt
    _unregister_classes()


def resolved_backend(scene) -> str:
    """The backend a bake in ``scene`` would use now ('EMBREE' or 'BVH')."""
    return raytrace.resolve_backend(scene.prt.ray_backend)
