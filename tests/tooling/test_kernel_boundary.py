"""The kernel stays independent of Blender, and the package of its folder name: the kernel never
imports bpy, the add-on imports itself relatively, lower layers never import higher ones.

Imports every kernel module in a fresh interpreter and checks that no Blender module was loaded
(ruff's banned-api catches the direct imports; this catches indirect ones), that no kernel module
imports the bpy side (`engine`), which sits above it, and that the package imports itself only
relatively, since inside Blender it is `bl_ext.<repo>.ember`, not `ember`.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
# Top-level names of the modules that Blender (or bpy as a module) provides.
BLENDER_MODULES = {
    "bpy",
    "_bpy",
    "bpy_extras",
    "bpy_types",
    "mathutils",
    "gpu",
    "gpu_extras",
    "bmesh",
    "bl_math",
    "aud",
    "imbuf",
    "idprop",
    "freestyle",
}

IMPORT_ALL_KERNEL = """
import importlib, json, pkgutil, sys
import ember.kernel
names = [m.name for m in pkgutil.walk_packages(ember.kernel.__path__, "ember.kernel.")]
for name in names:
    importlib.import_module(name)
report = {"init": ember.kernel.__file__, "imported": names, "modules": sorted(sys.modules)}
print(json.dumps(report))
"""


def test_importing_the_kernel_loads_no_blender_module(tmp_path: Path) -> None:
    # -P and a neutral cwd: only the venv's `ember` path entry can provide the package.
    result = subprocess.run(
        [sys.executable, "-P", "-c", IMPORT_ALL_KERNEL],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, f"importing ember.kernel failed:\n{result.stderr}"
    report = json.loads(result.stdout.strip().splitlines()[-1])
    # `ember` must be this checkout, not some other copy on the path.
    assert Path(report["init"]).resolve() == REPO_ROOT / "kernel" / "__init__.py"
    loaded = sorted({m.split(".")[0] for m in report["modules"]} & BLENDER_MODULES)
    assert not loaded, f"the kernel loaded Blender modules: {loaded}"


def absolute_imports(path: Path) -> set[str]:
    """Modules that the file at `path` (inside the `ember` package) imports, made absolute."""
    rel = path.relative_to(REPO_ROOT)
    package = ["ember", *rel.parent.parts]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = [*base, *(node.module.split(".") if node.module else [])]
            found.add(".".join(module))
            found.update(".".join([*module, alias.name]) for alias in node.names)
    return found


def test_kernel_never_imports_the_bpy_side() -> None:
    offenders = {}
    for path in sorted((REPO_ROOT / "kernel").rglob("*.py")):
        bad = sorted(
            m
            for m in absolute_imports(path)
            if m == "ember.engine" or m.startswith("ember.engine.")
        )
        if bad:
            offenders[str(path.relative_to(REPO_ROOT))] = bad
    assert not offenders, f"kernel modules importing engine: {offenders}"


def package_files() -> list[Path]:
    """The add-on's own Python files: the root __init__.py, kernel/ and engine/."""
    files = [REPO_ROOT / "__init__.py"] if (REPO_ROOT / "__init__.py").exists() else []
    for folder in ("kernel", "engine"):
        files += sorted((REPO_ROOT / folder).rglob("*.py"))
    return files


def test_package_imports_itself_relatively() -> None:
    offenders = {}
    for path in package_files():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            bad = [n for n in names if n == "ember" or n.startswith("ember.")]
            if bad:
                offenders.setdefault(str(path.relative_to(REPO_ROOT)), []).extend(bad)
    assert not offenders, f"absolute imports of the package (use relative ones): {offenders}"
