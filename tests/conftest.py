"""Test set-up shared by every test module.

Engine tests (``prt_addon``) import no Blender module. Blender tests use the fixtures below:

- ``blender``: bpy imported with throw-away user folders (see ``tools/blender_session.py``).
- ``addon``: the add-on enabled from the source tree through a local extension repository;
  yields its package (``bl_ext.prt_source.prt``).
- ``api``, ``storage``: the add-on's ``api`` and ``bridge.storage`` modules.
- ``empty_scene``: the add-on enabled and the file reset to an empty factory scene.
- ``gpu_backend``: a GPU context (Workbench frame or ``gpu.init()``); yields e.g. 'OPENGL'. Tests
  that use it carry the ``gpu`` marker and show their backend in the pytest output.

``PRT_GPU_BACKEND`` (OPENGL or VULKAN, set by ``./dev test``) names the backend the GPU tests must
run on; a mismatch fails the tests instead of silently testing another backend.
"""

from __future__ import annotations

import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
sys.path.insert(0, ROOT)  # `import prt_addon` for the engine tests

import blender_session  # noqa: E402

blender_session.prepare_environment()

_GPU_INFO: dict[str, str] = {}


def pytest_configure(config):
    # One policy for Embree: the suite requires it (./dev setup installs it); only the tests about
    # its absence simulate that, by blocking the module in a subprocess.
    from prt_addon import raytrace

    status = raytrace.embree_status()
    if not status.available:
        raise pytest.UsageError(f"the test suite needs embreex (./dev setup installs it): {status.error}")
    config.addinivalue_line("markers", "gpu: needs a GPU context (run on every backend)")
    config.addinivalue_line("markers", "slow: takes more than a few seconds (still run by ./dev test)")


def pytest_report_header(config):
    from importlib import metadata

    try:  # without importing bpy: the engine tests never start Blender
        blender = f"bpy {metadata.version('bpy')}"
    except metadata.PackageNotFoundError:
        blender = "no bpy in this interpreter"
    wanted = os.environ.get("PRT_GPU_BACKEND", "any")
    return f"prt: {blender}, Python {sys.version.split()[0]}, GPU backend requested: {wanted}"


@pytest.fixture(scope="session")
def blender():
    import bpy

    return bpy


@pytest.fixture(scope="session")
def _addon_module(blender):
    module = blender_session.enable_source_addon()
    yield module
    if module in blender.context.preferences.addons:
        blender_session.disable(module)


@pytest.fixture
def addon(_addon_module, blender):
    if _addon_module not in blender.context.preferences.addons:
        blender_session.enable(_addon_module)
    return blender_session.addon_module(_addon_module)


@pytest.fixture
def api(addon):
    """The add-on's scripting API (``bl_ext.prt_source.prt.api``)."""
    from importlib import import_module

    return import_module(addon.__name__ + ".api")


@pytest.fixture
def storage(addon):
    """The add-on's ``bridge.storage`` (bake records and attribute blocks)."""
    from importlib import import_module

    return import_module(addon.__name__ + ".bridge.storage")


@pytest.fixture
def empty_scene(addon, blender):
    """The add-on enabled and an empty factory scene.

    ``read_homefile(use_factory_startup=True)`` loads the factory start-up file but keeps the
    preferences (``read_factory_settings`` would also reset them, dropping the extension
    repository and so the add-on).
    """
    blender.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert addon.__name__ in blender.context.preferences.addons
    assert len(blender.data.objects) == 0
    return blender.context.scene


@pytest.fixture(scope="session")
def _gpu_session(blender, _addon_module):
    addon = blender_session.addon_module(_addon_module)
    from importlib import import_module

    context = import_module(addon.__name__ + ".gpu_shaders.context")
    context.ensure_gpu_context()
    import gpu

    backend = gpu.platform.backend_type_get()
    _GPU_INFO["backend"] = backend
    _GPU_INFO["renderer"] = gpu.platform.renderer_get()
    return backend


@pytest.fixture
def gpu_backend(_gpu_session, record_property):
    wanted = os.environ.get("PRT_GPU_BACKEND", "").upper()
    record_property("gpu_backend", _gpu_session)
    if wanted and wanted != _gpu_session:
        pytest.fail(f"PRT_GPU_BACKEND={wanted} but Blender started {_gpu_session}")
    return _gpu_session


def pytest_report_teststatus(report, config):
    """Show the GPU backend next to each GPU test's outcome (``PASSED [OPENGL]``)."""
    if report.when != "call":
        return None
    backend = dict(report.user_properties).get("gpu_backend")
    if backend is None:
        return None
    word = report.outcome.upper()
    return (
        report.outcome,
        report.outcome[0].upper() if report.outcome != "passed" else ".",
        f"{word} [{backend}]",
    )


def pytest_terminal_summary(terminalreporter):
    gpu_tests = [
        (rep.nodeid, dict(rep.user_properties)["gpu_backend"], rep.outcome)
        for outcome in ("passed", "failed")
        for rep in terminalreporter.stats.get(outcome, [])
        if rep.when == "call" and "gpu_backend" in dict(rep.user_properties)
    ]
    if gpu_tests:
        terminalreporter.section("GPU tests and the backend they ran on")
        renderer = _GPU_INFO.get("renderer", "")
        for nodeid, backend, outcome in gpu_tests:
            terminalreporter.write_line(f"{backend:7s} {outcome:7s} {nodeid}  ({renderer})")
