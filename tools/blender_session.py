"""Headless bpy sessions for the project's commands and tests (not shipped in the zip).

Call :func:`prepare_environment` *before* ``import bpy``: it points Blender's user folders at a
throw-away directory (so tests and demos never touch the user's Blender configuration or
extensions) and, for ``PRT_GPU_BACKEND=OPENGL``, hides the Vulkan driver so that Blender 5.3
falls back to OpenGL (Blender has no switch for this in the bpy module).

After ``import bpy``, :func:`enable_source_addon` enables the add-on straight from the source
tree through a local extension repository that links to it (as Blender's own extension
development set-up does), and :func:`install_zip` installs a built zip the way an artist's
"Install from Disk" does.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON_ID = "prt"
SOURCE_REPO = "prt_source"

_state: dict[str, str] = {}


def prepare_environment(*, keep_user_config: bool = False) -> str:
    """Set the environment variables bpy reads at start-up; returns the temporary folder."""
    if "tmp" in _state:
        return _state["tmp"]
    tmp = tempfile.mkdtemp(prefix="prt-blender-")
    atexit.register(shutil.rmtree, tmp, True)
    _state["tmp"] = tmp
    if not keep_user_config:
        os.environ["BLENDER_USER_RESOURCES"] = os.path.join(tmp, "user")
    backend = os.environ.get("PRT_GPU_BACKEND", "").upper()
    if backend == "OPENGL":
        missing = os.path.join(tmp, "no-vulkan-driver.json")
        os.environ["VK_ICD_FILENAMES"] = missing  # Vulkan loader < 1.3.234
        os.environ["VK_DRIVER_FILES"] = missing  # newer loaders
    elif backend not in ("", "VULKAN"):
        raise SystemExit(f"PRT_GPU_BACKEND must be OPENGL or VULKAN, not {backend!r}")
    return tmp


def _new_repo(module: str, directory: str):
    import bpy

    repos = bpy.context.preferences.extensions.repos
    for repo in list(repos):
        if repo.module == module:
            repos.remove(repo)
    return repos.new(name=module, module=module, custom_directory=directory, source="USER")


def enable_source_addon() -> str:
    """Enable the add-on from this source tree; returns its module name (``bl_ext.…``)."""
    directory = os.path.join(prepare_environment(), SOURCE_REPO)
    os.makedirs(directory, exist_ok=True)
    link = os.path.join(directory, ADDON_ID)
    if not os.path.lexists(link):
        os.symlink(ROOT, link, target_is_directory=True)
    _new_repo(SOURCE_REPO, directory)
    module = f"bl_ext.{SOURCE_REPO}.{ADDON_ID}"
    enable(module)
    return module


def enable(module: str) -> None:
    """Enable an add-on module and raise if Blender reported a failure."""
    import addon_utils

    errors = []
    addon_utils.enable(module, default_set=True, handle_error=errors.append)
    if errors or not addon_utils.check(module)[1]:
        detail = f": {errors[0]!r}" if errors else ""
        raise RuntimeError(f"could not enable {module}{detail}")


def disable(module: str) -> None:
    import addon_utils

    addon_utils.disable(module, default_set=True)


def install_zip(zip_path: str, repo_module: str = "prt_installed") -> str:
    """Install a built extension zip into a temporary user repository and enable it."""
    import bpy

    directory = os.path.join(prepare_environment(), repo_module)
    os.makedirs(directory, exist_ok=True)
    _new_repo(repo_module, directory)
    result = bpy.ops.extensions.package_install_files(
        filepath=os.path.abspath(zip_path), repo=repo_module, enable_on_install=True
    )
    module = f"bl_ext.{repo_module}.{ADDON_ID}"
    if result != {"FINISHED"} or module not in bpy.context.preferences.addons:
        raise RuntimeError(f"installing {zip_path} did not enable {module} ({result})")
    return module


def addon_module(module: str):
    """The imported add-on package (``bl_ext.<repo>.prt``)."""
    import importlib

    return importlib.import_module(module)
