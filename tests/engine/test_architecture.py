"""The layout's rules, checked on the source: data flows down, modules stay small, and the
method registry is the only list of methods."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).parents[2]
#: What ships in the extension (the add-on and the engine), not the dev tools.
SHIPPED = [
    p
    for p in ROOT.rglob("*.py")
    if p.relative_to(ROOT).parts[0]
    not in ("tests", "tools", "benchmarks", ".venv", "wheels", "dist", "build", "out")
]

MAX_FUNCTION_LINES = 120
MAX_CLASS_LINES = 250


def definitions():
    for path in SHIPPED:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                yield path.relative_to(ROOT), node, node.end_lineno - node.lineno + 1


def test_the_shipped_sources_are_found():
    names = {str(p.relative_to(ROOT)) for p in SHIPPED}
    assert {
        "__init__.py",
        "api.py",
        "bridge/job.py",
        "prt_addon/pipeline.py",
        "gpu_shaders/viewport.py",
    } <= names


def test_no_function_or_class_is_too_long():
    long = [
        f"{path}:{node.lineno} {node.name} ({lines} lines)"
        for path, node, lines in definitions()
        if lines > (MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES)
    ]
    assert long == []


def imports(path):
    """``(module, names)`` of every import statement, relative ones as written (``..api``)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield "." * node.level + (node.module or ""), [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []


@pytest.mark.parametrize("package", ["gpu_shaders", "bridge", "prt_addon"])
def test_data_flows_down(package):
    """gpu_shaders and bridge never import the API or the UI (nothing calls them back); the
    engine imports neither the bridge, nor the GPU side, nor Blender."""
    ui = ("api", "operators", "panels", "properties")
    forbidden = {
        "gpu_shaders": ui,
        "bridge": (*ui, "gpu_shaders"),
        "prt_addon": (*ui, "bridge", "gpu_shaders"),
    }
    offenders = []
    for path in (ROOT / package).rglob("*.py"):
        for module, names in imports(path):
            targets = [module.lstrip(".")] + [f"{module.lstrip('.')}.{n}".lstrip(".") for n in names]
            if any(t.split(".")[0] in forbidden[package] for t in targets if module.startswith(".")):
                offenders.append(f"{path.relative_to(ROOT)}: from {module} import {', '.join(names)}")
    assert offenders == []


def test_gpu_shaders_use_no_private_names_of_other_modules():
    """Neither ``from x import _name`` nor ``module._name`` on an imported module."""
    offenders = []
    for path in (ROOT / "gpu_shaders").glob("*.py"):
        tree = ast.parse(path.read_text())
        modules = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                offenders += [
                    f"{path.name}: from {node.module} import {a.name}"
                    for a in node.names
                    if a.name.startswith("_")
                ]
                modules |= {a.asname or a.name for a in node.names}
            elif isinstance(node, ast.Import):
                modules |= {(a.asname or a.name).split(".")[0] for a in node.names}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                if node.value.id in modules and node.attr.startswith("_") and not node.attr.startswith("__"):
                    offenders.append(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")
    assert offenders == []


#: Modules that may name transfer methods: the registry's own, and Auto, whose decisions choose
#: among the methods it knows how to measure.
MAY_NAME_METHODS = ("prt_addon/methods/", "prt_addon/auto.py")


def test_methods_are_named_only_in_the_registry_and_auto():
    """No other shipped module spells a method's name: the rest works from the registry."""
    from prt_addon import methods

    names = set(methods.names())
    offenders = []
    for path in SHIPPED:
        rel = str(path.relative_to(ROOT))
        if rel.startswith(MAY_NAME_METHODS):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in names:
                offenders.append(f"{rel}:{node.lineno}: {node.value!r}")
    assert offenders == []


def test_every_method_has_its_glsl_file():
    from prt_addon import methods

    for method in methods.items():
        assert (ROOT / "gpu_shaders" / f"method_{method.glsl}.glsl").is_file(), method.name
