"""The add-on registers cleanly, exposes its operators and settings, and unregisters without leaks."""

import importlib

import blender_session
import bpy
import pytest

OPERATORS = (
    "system_info",
    "render_preview",
    "bake",
    "delete_bake",
    "export_colors",
    "load_hdri",
    "rotate_environment",
)
#: Operators that refuse in an empty scene (no HDRI, nothing baked), with the message they give.
REFUSED_IN_AN_EMPTY_SCENE = {"bake": "The World has no HDRI", "export_colors": "Select a baked object"}


#: Words Blender's Title Case leaves in lower case.
SMALL_WORDS = {"a", "an", "and", "as", "at", "by", "for", "in", "of", "on", "or", "the", "to"}


def is_title_case(label: str) -> bool:
    words = label.split()
    return all(w[0].isupper() or (k > 0 and w in SMALL_WORDS) for k, w in enumerate(words))


def test_title_case_check():
    assert is_title_case("Lighting to Color Attribute") and is_title_case("Bake PRT")
    assert not is_title_case("Bake transfer") and not is_title_case("to Color")


def our_handlers(module_prefix):
    found = []
    for name in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, name)
        if isinstance(handlers, list):
            found += [
                f"{name}:{h.__name__}"
                for h in handlers
                if getattr(h, "__module__", "").startswith(module_prefix)
            ]
    return found


def our_classes():
    return sorted(name for name in dir(bpy.types) if name.startswith("PRT_"))


def test_operators_and_settings_exist(empty_scene, addon):
    for name in OPERATORS:
        op = getattr(bpy.ops.prt, name)
        assert op.poll() is (name not in REFUSED_IN_AN_EMPTY_SCENE), f"prt.{name}: poll in an empty scene"
        rna = op.get_rna_type()
        assert rna.description, f"prt.{name} has no tooltip"
        assert is_title_case(rna.name), f"prt.{name}: label {rna.name!r} is not in Title Case"
        assert not rna.name.lower().startswith("prt "), f"prt.{name}: the label repeats the add-on's name"
    assert isinstance(empty_scene.prt.ray_backend, str)
    obj = bpy.data.objects.new("Empty", None)
    assert obj.prt.use_prt is True
    assert "PRT_PT_bake" in dir(bpy.types) and "PRT_MT_object" in dir(bpy.types)


def test_register_unregister_twice_leaves_nothing(addon):
    module = addon.__name__
    for _ in range(2):
        blender_session.disable(module)
        assert our_classes() == []
        assert not hasattr(bpy.types.Scene, "prt")
        assert not hasattr(bpy.types.Object, "prt")
        assert our_handlers(module) == []
        for name in OPERATORS:
            assert name not in dir(bpy.ops.prt)
            with pytest.raises(KeyError):
                getattr(bpy.ops.prt, name).get_rna_type()
        blender_session.enable(module)
        assert our_classes() != []
        assert sorted(our_handlers(module)) == [
            "depsgraph_update_post:_data_changed",
            "depsgraph_update_post:_forget_status",
            "frame_change_post:_frame_changed",
            "load_post:_clear_caches",
            "load_post:_forget_status",
            "load_post:_restore_draw_handler",
            "load_post:upgrade_settings",
            "load_pre:_free_gpu_resources",
        ]
        viewport = importlib.import_module(module + ".gpu_shaders.viewport")
        assert viewport.handler_count() == 1
    shaders = __import__(module + ".gpu_shaders.shaders", fromlist=["x"])
    viewport = importlib.import_module(module + ".gpu_shaders.viewport")
    blender_session.disable(module)
    assert shaders.cached_names() == [] and viewport.cached_objects() == []
    assert viewport.handler_count() == 0  # the draw handler is removed
    assert our_handlers(module) == []
    blender_session.enable(module)


def test_bake_backend_setting_reports_clearly(empty_scene):
    assert bpy.ops.prt.system_info() == {"FINISHED"}
    empty_scene.prt.ray_backend = "BVH"
    assert bpy.ops.prt.system_info() == {"FINISHED"}


def test_render_preview_without_camera_is_a_clear_error(empty_scene, tmp_path, capsys):
    path = tmp_path / "frame.png"
    before = (len(bpy.data.objects), len(bpy.data.images), len(bpy.data.scenes))
    with pytest.raises(RuntimeError, match="has no camera"):
        # In background mode an operator's ERROR report is raised as RuntimeError by bpy.ops.
        bpy.ops.prt.render_preview(filepath=str(path))
    assert not path.exists()
    assert (len(bpy.data.objects), len(bpy.data.images), len(bpy.data.scenes)) == before


def test_panels_and_preferences_exist(addon, empty_scene):
    for name in ("PRT_PT_environment", "PRT_PT_bake", "PRT_PT_display", "PRT_PT_object", "PRT_UL_meshes"):
        assert name in dir(bpy.types), name
    prefs = bpy.context.preferences.addons[addon.__name__].preferences
    assert prefs.default_backend == "AUTO" and prefs.threads == 0


def test_rotate_environment_operator(addon, empty_scene):
    operators = importlib.import_module(addon.__name__ + ".operators")
    settings = empty_scene.prt
    assert bpy.ops.prt.rotate_environment(delta=0.5) == {"FINISHED"}
    assert settings.env_rotation == pytest.approx(0.5)
    angle = operators.rotate_by_drag(empty_scene, 0.5, 250)  # what a drag of 250 pixels does
    assert angle == pytest.approx(0.5 + 250 * 2 * 3.141592653589793 / 1000)


class _FakeLayout:
    """Records what a panel draws (UI drawing itself needs a window)."""

    def __init__(self):
        self.calls = []
        self.enabled = True

    def _record(self, kind, *args, **kwargs):
        self.calls.append((kind, args, kwargs))
        return self

    def label(self, **kwargs):
        return self._record("label", **kwargs)

    def prop(self, *args, **kwargs):
        return self._record("prop", *args[1:], **kwargs)

    def operator(self, *args, **kwargs):
        self._record("operator", *args, **kwargs)
        return type("OperatorProperties", (), {})()

    def row(self, **kwargs):
        return self

    def column(self, **kwargs):
        return self

    def template_list(self, *args, **kwargs):
        return self._record("template_list", *args, **kwargs)


def test_every_panel_draws_without_errors(addon, empty_scene):
    """Run each panel's draw() with a recording layout, before and after a bake."""
    import scenes

    api = importlib.import_module(addon.__name__ + ".api")
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    bpy.context.view_layer.objects.active = bpy.data.objects[monkey]
    panels = ("PRT_PT_environment", "PRT_PT_bake", "PRT_PT_display", "PRT_PT_object")
    texts = []
    for baked in (False, True):
        if baked:
            api.bake([monkey], method="SHADOWED", lmax=2, samples=8)
            bpy.context.view_layer.update()
        for name in panels:
            panel = getattr(bpy.types, name)
            fake = type("FakePanel", (), {"layout": _FakeLayout()})()
            panel.draw(fake, bpy.context)
            texts += [kw.get("text", "") for kind, _, kw in fake.layout.calls if kind == "label"]
        row = type("FakeList", (), {})()
        bpy.types.PRT_UL_meshes.draw_item(
            row, bpy.context, fake.layout, None, bpy.data.objects[monkey], 0, None, ""
        )
        texts += [kw.get("text", "") for kind, _, kw in fake.layout.calls if kind == "label"]
    assert any("The World has no HDRI" in t for t in texts)
    assert "Not Baked" in texts  # the list's row before the bake
    assert any(t.startswith("Baked, ") and t.endswith("MB") for t in texts)  # and after it
    # Suzanne without subdivision is coarse for her shadows: the bake added detail on a companion
    assert any(t.startswith("Storage: companion (") for t in texts)
    details = [t for t in texts if t.startswith("Detail")]
    assert any(t.startswith("Detail: interpolating between its") for t in details), details  # wrapped
    assert not any("lmax" in t for t in texts if not t.startswith(("Storage", "Lmax")))


def test_long_reasons_are_wrapped_to_the_panel(addon, empty_scene):
    """An automatic bake's reasons are long; the object panel lays each out as wrapped lines."""
    import scenes

    api = importlib.import_module(addon.__name__ + ".api")
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    bpy.context.view_layer.objects.active = bpy.data.objects[monkey]
    report = api.bake([monkey], target=0.08)
    fake = type("FakePanel", (), {"layout": _FakeLayout()})()

    class NarrowContext:  # the context of a 300-pixel-wide properties region
        region = type("Region", (), {"width": 300})()

        def __getattr__(self, name):
            return getattr(bpy.context, name)

    bpy.types.PRT_PT_object.draw(fake, NarrowContext())
    lines = [kw.get("text", "") for kind, _, kw in fake.layout.calls if kind == "label"]
    mode = "Method: " + report["objects"][monkey]["reasons"]["method"]
    assert len(mode) > 60  # long enough to need wrapping in a 300-pixel panel
    start = next(k for k, line in enumerate(lines) if mode.startswith(line))
    wrapped = []
    for line in lines[start:]:
        wrapped.append(line)
        if " ".join(wrapped) == mode:
            break
    assert " ".join(wrapped) == mode and len(wrapped) > 1
    scale = bpy.context.preferences.system.ui_scale or 1.0  # 0 in background mode
    assert max(len(line) for line in wrapped) <= 300 / (7 * scale)


def test_blender_merges_draw_handlers_after_the_view_transform():
    """gpu_shaders/display.py rests on how this Blender shows POST_VIEW drawing: its display
    shader (compiled into bpy) merges the overlay after OCIO_to_display, with a 2.2 power.
    If a Blender version changes that, this fails and the table must be revisited."""
    import mmap
    import pathlib

    # bpy.__file__ is the Python package inside the wheel (bpy/<version>/scripts/modules/bpy).
    candidates = [parent / "__init__.so" for parent in pathlib.Path(bpy.__file__).parents]
    binary = next((path for path in candidates if path.is_file()), None)
    if binary is None:
        pytest.skip("no bpy shared library found")
    with open(binary, "rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
        start = data.find(b"OCIO_ProcessColor(float4 col, float4 col_overlay)")
        assert start >= 0
        body = data[start : start + 2500]
    to_display = body.find(b"col = OCIO_to_display(col);")
    merge = body.find(b"col += col_overlay;")
    assert 0 <= to_display < merge  # the overlay is added after the view transform
    assert b"2.2))" in body[to_display:merge] and b"(1.0 / 2.2))" in body[merge:]
