"""The package layout: every module imports alone (a fresh interpreter each, so no import order
hides a cycle), no function-level import of a vitas module dodges one, the layers import only
downward, and no source file grows past 700 lines."""

from __future__ import annotations

import ast
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "vitas"


def _modules() -> list[str]:
    mods = []
    for f in sorted(PKG.rglob("*.py")):
        parts = list(f.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods.append(".".join(parts))
    return mods


MODULES = _modules()


def _vitas_imports(tree: ast.AST) -> list[tuple[int, str, bool]]:
    """(line, imported vitas module, inside a function?) for every import of a vitas module."""
    out: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((child.lineno, a.name, f) for a in child.names if a.name.split(".")[0] == "vitas")
            elif (isinstance(child, ast.ImportFrom) and child.module and child.level == 0
                  and child.module.split(".")[0] == "vitas"):
                out.append((child.lineno, child.module, f))
            visit(child, f)

    visit(tree, False)
    return out


def test_module_list_is_complete():
    assert "vitas.methods.vitas" in MODULES and "vitas.losses" in MODULES and len(MODULES) > 40


def test_no_function_level_import_of_a_vitas_module():
    bad = []
    for f in PKG.rglob("*.py"):
        for line, mod, in_func in _vitas_imports(ast.parse(f.read_text())):
            if in_func:
                bad.append(f"{f.relative_to(SRC)}:{line} imports {mod} inside a function")
    assert not bad, "\n".join(bad)


# layer -> the vitas modules it must not import (the layers of docs/extending.md)
_FORBIDDEN = {
    "vitas.spec": ("vitas.methods", "vitas.rl", "vitas.il", "vitas.envs", "vitas.nets"),
    "vitas.losses": ("vitas.methods", "vitas.rl", "vitas.il", "vitas.envs", "vitas.nets"),
    "vitas.nets": ("vitas.methods", "vitas.rl", "vitas.il", "vitas.envs"),
    "vitas.methods.base": ("vitas.methods.vitas", "vitas.methods.baselines", "vitas.methods.registry",
                           "vitas.rl", "vitas.il", "vitas.envs"),
    "vitas.methods.vitas": ("vitas.methods.registry", "vitas.rl", "vitas.il", "vitas.envs"),
    "vitas.methods.baselines": ("vitas.methods.registry", "vitas.rl", "vitas.il", "vitas.envs"),
    "vitas.methods.registry": ("vitas.rl", "vitas.il", "vitas.envs"),
    "vitas.envs": ("vitas.methods", "vitas.rl", "vitas.il"),
    "vitas.rl": ("vitas.il",),
    "vitas.il": ("vitas.rl",),
    "vitas.stats": ("vitas.rl", "vitas.il", "vitas.methods", "vitas.envs"),
    "vitas.config": ("vitas.rl", "vitas.il", "vitas.methods", "vitas.envs"),
}
# vitas.experiments (sweeps, reports) sits above rl / il and below cli: no layer below imports it;
# inside it, stats and paper_results import no vitas module, trial only checkpoint and config
_FORBIDDEN = {k: (*v, "vitas.experiments") for k, v in _FORBIDDEN.items()}
_FORBIDDEN["vitas.experiments.stats"] = ("vitas",)
_FORBIDDEN["vitas.experiments.paper_results"] = ("vitas",)
_FORBIDDEN["vitas.experiments.trial"] = ("vitas.rl", "vitas.il", "vitas.methods", "vitas.envs",
                                         "vitas.nets", "vitas.experiments.sweep",
                                         "vitas.experiments.report")
_FORBIDDEN["vitas.experiments.report"] = ("vitas.rl", "vitas.il", "vitas.methods", "vitas.envs",
                                          "vitas.experiments.sweep")
# vitas.robot (recordings, import, LeRobot, tactile reader) sits beside rl / il, above envs and
# il.data: no layer below imports it, and it imports neither rl nor experiments
_FORBIDDEN = {k: (*v, "vitas.robot") for k, v in _FORBIDDEN.items()}
_FORBIDDEN["vitas.robot"] = ("vitas.rl", "vitas.experiments")


def test_layers_import_only_downward():
    bad = []
    for f in PKG.rglob("*.py"):
        mod = ".".join(f.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        rules = [v for k, v in _FORBIDDEN.items() if mod == k or mod.startswith(k + ".")]
        for line, imp, _ in _vitas_imports(ast.parse(f.read_text())):
            for forbidden in (x for r in rules for x in r):
                if imp == forbidden or imp.startswith(forbidden + "."):
                    bad.append(f"{mod}:{line} imports {imp} (layer {forbidden} is above it)")
    assert not bad, "\n".join(bad)


def test_no_source_file_over_700_lines():
    big = {str(f.relative_to(SRC)): n for f in PKG.rglob("*.py") if (n := len(f.read_text().splitlines())) >= 700}
    assert not big, big


def _import_alone(mod: str) -> tuple[str, int, str]:
    r = subprocess.run([sys.executable, "-c", f"import {mod}"], check=False, capture_output=True,
                       text=True, timeout=300)
    return mod, r.returncode, r.stderr[-2000:]


@pytest.mark.slow
def test_every_module_imports_alone_in_a_fresh_interpreter():
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_import_alone, MODULES))
    failed = [f"{m} (exit {rc}):\n{err}" for m, rc, err in results if rc != 0]
    assert not failed, "\n\n".join(failed)
    noisy = [f"{m}: {err}" for m, rc, err in results if rc == 0 and err.strip()]
    assert not noisy, "\n\n".join(noisy)  # importing prints nothing on stderr either
