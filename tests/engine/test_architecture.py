"""The layout's rules, checked on the source: data flows down, modules stay small, and the
method registry is the only list of methods."""

import ast
import pathlib
import re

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
    """gpu_shaders and bridge never import the API (nothing calls it back); the engine imports
    neither the bridge, nor the GPU side, nor Blender."""
    forbidden = {"gpu_shaders": ("api",), "bridge": ("api", "gpu_shaders", "operators", "panels")}
    forbidden["prt_addon"] = ("api", "bridge", "gpu_shaders", "operators", "panels", "properties")
    offenders = []
    for path in (ROOT / package).rglob("*.py"):
        for module, names in imports(path):
            targets = [module.lstrip(".")] + [f"{module.lstrip('.')}.{n}".lstrip(".") for n in names]
            if any(t.split(".")[0] in forbidden[package] for t in targets if module.startswith(".")):
                offenders.append(f"{path.relative_to(ROOT)}: from {module} import {', '.join(names)}")
    assert offenders == []


def test_gpu_shaders_use_no_private_names_of_other_modules():
    pattern = re.compile(r"\b(api|bridge|world|drawing|storage|materials|properties)\._[a-z]")
    offenders = [
        f"{path.relative_to(ROOT)}:{k + 1}: {line.strip()}"
        for path in (ROOT / "gpu_shaders").glob("*.py")
        for k, line in enumerate(path.read_text().splitlines())
        if pattern.search(line)
    ]
    assert offenders == []


def test_methods_are_listed_in_the_registry_only():
    """No module outside the engine's registry spells out the list of transfer methods."""
    literal = re.compile(r"""["']UNSHADOWED["'].{0,40}["']SHADOWED["']""")
    offenders = [
        str(path.relative_to(ROOT))
        for path in SHIPPED
        if "prt_addon/methods" not in str(path) and literal.search(path.read_text())
    ]
    assert offenders == []


def test_every_method_has_its_glsl_file():
    from prt_addon import methods

    for method in methods.items():
        assert (ROOT / "gpu_shaders" / f"method_{method.glsl}.glsl").is_file(), method.name
