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


def _private_uses(path):
    """``from x import _name`` and ``module._name`` on an imported module, in one file."""
    tree = ast.parse(path.read_text())
    modules, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found += [
                f"{node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}"
                for a in node.names
                if a.name.startswith("_") and a.name != "__version__"
            ]
            modules |= {a.asname or a.name for a in node.names}
        elif isinstance(node, ast.Import):
            modules |= {(a.asname or a.name).split(".")[0] for a in node.names}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            root = node.value
            while isinstance(root, ast.Attribute):  # pkg.module._name too
                root = root.value
            if isinstance(root, ast.Name) and root.id in modules:
                found.append(f"{node.lineno}: {ast.unparse(node)}")
    return found


def test_no_module_uses_private_names_of_another():
    """Across every shipped module: neither ``from x import _name`` nor ``module._name`` on an
    imported module (what one module needs of another is public)."""
    offenders = [f"{path.relative_to(ROOT)}:{use}" for path in SHIPPED for use in _private_uses(path)]
    assert offenders == []


def _string_constants(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def test_methods_are_named_only_in_their_packages():
    """No shipped module outside ``prt_addon/methods/`` spells a method's name: Auto, the
    pipeline, the API, the bridge and the GPU side work from the registry and the declarations."""
    from prt_addon import methods

    names = set(methods.names())
    offenders = [
        f"{path.relative_to(ROOT)}:{line}: {value!r}"
        for path in SHIPPED
        if not str(path.relative_to(ROOT)).startswith("prt_addon/methods/")
        for line, value in _string_constants(path)
        if value in names
    ]
    assert offenders == []


def test_no_module_outside_the_methods_imports_a_method_package():
    """What a method's package holds is its own: no shipped module outside
    ``prt_addon/methods/`` imports one (``prt_addon.methods`` itself, the registry, is public)."""
    from prt_addon import methods

    offenders = []
    for path in SHIPPED:
        rel = str(path.relative_to(ROOT))
        if rel.startswith("prt_addon/methods/"):
            continue
        for module, names in imports(path):
            parts = module.lstrip(".").split(".")
            if "methods" not in parts:
                continue
            after = parts[parts.index("methods") + 1 :]
            if (after and after[0] in methods.PACKAGES) or (not after and set(names) & set(methods.PACKAGES)):
                offenders.append(f"{rel}: from {module} import {', '.join(names)}")
    assert offenders == []


def test_no_module_outside_the_methods_and_bases_reads_a_basis():
    """How a method's lighting turns is its declared ``rotation``; its basis is its own business
    (no ``.basis`` outside ``prt_addon/methods/`` and ``prt_addon/bases/``)."""
    offenders = [
        f"{path.relative_to(ROOT)}:{node.lineno}"
        for path in SHIPPED
        if not str(path.relative_to(ROOT)).startswith(("prt_addon/methods/", "prt_addon/bases/"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Attribute) and node.attr == "basis"
    ]
    assert offenders == []


def test_operators_go_through_the_api():
    """An operator reads its settings, calls the API and reports: beyond its own package it
    imports the API and the properties only (and Blender)."""
    offenders = []
    for path in (ROOT / "operators").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or node.level < 2:
                continue  # Blender's modules, or the operators' own
            used = [node.module.split(".")[0]] if node.module else [a.name for a in node.names]
            if set(used) - {"api", "properties"}:
                offenders.append(f"{path.name}:{node.lineno}: from {'.' * node.level}{node.module or ''}")
    assert offenders == []


def test_every_method_names_glsl_that_defines_its_radiance():
    """Each method's GLSL files exist in its package and together define ``prt_radiance``."""
    from prt_addon import methods

    for method in methods.items():
        assert method.glsl, method.name
        assert "vec3 prt_radiance(" in method.glsl_source(), method.name


def test_test_modules_have_unique_names():
    """pytest imports test files by basename (no packages under tests/): two files of one name
    in different folders stop the whole run at collection."""
    root = pathlib.Path(__file__).parents[1]
    seen = {}
    for path in sorted(root.rglob("test_*.py")):
        seen.setdefault(path.name, []).append(str(path.relative_to(root)))
    assert {name: paths for name, paths in seen.items() if len(paths) > 1} == {}
