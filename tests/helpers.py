"""Helpers for tests that need a fresh interpreter (blocked modules, a second add-on copy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

from bundled import bundled_hdris  # noqa: F401  (re-exported for the tests; tools/ is on sys.path)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BLOCKER = textwrap.dedent(
    """
    import importlib.abc, sys
    class _Blocker(importlib.abc.MetaPathFinder):
        def __init__(self, names):
            self.names = set(names)
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in self.names:
                raise ImportError(f"{name} is blocked by the test")
            return None
    def block(*names):
        for name in names:
            sys.modules.pop(name, None)
        sys.meta_path.insert(0, _Blocker(names))
    """
)


def run_python(code: str, *, timeout: float = 300, env: dict | None = None) -> dict:
    """Run ``code`` in a new interpreter (this one's) and return the JSON it prints last.

    The code gets ``block(*names)`` to make modules unimportable, and ``ROOT`` on ``sys.path``
    plus ``tools/``. It must end by printing one JSON object on the last line of stdout.
    """
    prelude = BLOCKER + f"\nsys.path[:0] = [{ROOT!r}, {os.path.join(ROOT, 'tools')!r}]\n"
    proc = subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        cwd=ROOT,
    )
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    if proc.returncode != 0 or not lines:
        raise AssertionError(
            f"subprocess failed ({proc.returncode})\n--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}"
        )
    result = json.loads(lines[-1])
    result["_stdout"] = proc.stdout
    return result
