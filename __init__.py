"""PRT for Blender: precomputed radiance transfer baked into mesh attributes and relit live.

This file only registers and unregisters the add-on's parts; see README.md for the layout.
"""

from . import bridge, gpu_shaders, operators, panels, properties, render_engine
from .prt_addon import raytrace

# Registration order: settings first (operators and panels read them); unregistered in reverse.
_modules = (properties, bridge, gpu_shaders, render_engine, operators, panels)


def register():
    for module in _modules:
        module.register()
    status = raytrace.embree_status()
    if not status.available:
        print(f"PRT: embreex is unavailable ({status.error}); baking will use Blender's BVH")


def unregister():
    for module in reversed(_modules):
        module.unregister()
