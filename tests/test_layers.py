"""The package's layers: imports run down, never across or up.

Every module of ``models/`` and ``envs/`` is parsed (``ast``, so function-level imports count as
well) and each import resolved to a ``torchreps.*`` module name. ``torchreps.models`` may import
neither the learners nor the tasks; the tasks never import the learners; the simulation layer
(``torchreps.envs.sim``) never imports the tasks above it.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = {  # package name → folder
    "torchreps.models": ROOT / "models",
    "torchreps.envs": ROOT / "envs",
    "torchreps": ROOT / "torchreps",
}


def _modules(package: str) -> dict[str, pathlib.Path]:
    folder = PACKAGES[package]
    out = {}
    for path in folder.rglob("*.py"):
        rel = path.relative_to(folder).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        out[".".join([package, *parts])] = path
    return out


def imports_of(module: str, path: pathlib.Path) -> set[str]:
    """The absolute names of everything ``module`` imports (relative imports resolved)."""
    is_package = path.name == "__init__.py"
    base = module.split(".") if is_package else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - node.level + 1]
                name = ".".join(stem + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found.update(f"{name}.{alias.name}" for alias in node.names)
    return found


def _violations(package: str, forbidden: tuple[str, ...], skip: tuple[str, ...] = ()) -> list:
    bad = []
    for module, path in _modules(package).items():
        if module.startswith(skip):
            continue
        for name in imports_of(module, path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{module} imports {name}")
    return sorted(bad)


def test_models_import_neither_learners_nor_tasks():
    forbidden = ("torchreps.learners", "torchreps.envs", "torchreps.duals", "torchreps.policies")
    assert _violations("torchreps.models", forbidden) == []


def test_tasks_never_import_learners():
    assert _violations("torchreps.envs", ("torchreps.learners", "torchreps.training")) == []


def test_simulation_layer_never_imports_tasks():
    envs_modules = set(_modules("torchreps.envs")) - set(
        m for m in _modules("torchreps.envs") if m.startswith("torchreps.envs.sim")
    )
    forbidden = (*sorted(envs_modules - {"torchreps.envs"}), "torchreps.learners")
    bad = []
    for module, path in _modules("torchreps.envs").items():
        if not module.startswith("torchreps.envs.sim"):
            continue
        for name in imports_of(module, path):
            if name == "torchreps.envs" or any(
                name == f or name.startswith(f + ".") for f in forbidden
            ):
                bad.append(f"{module} imports {name}")
    assert bad == []


def test_no_top_level_models_or_envs_imports():
    """Nothing imports the folders by their file-system names (``import models``)."""
    bad = []
    for package in PACKAGES:
        for module, path in _modules(package).items():
            bad += [
                f"{module} imports {n}"
                for n in imports_of(module, path)
                if n.split(".")[0] in ("models", "envs")
            ]
    assert bad == []


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from torchreps.learners.gpreps import ReturnModel", "torchreps.learners.gpreps"),
        ("from ..learners import base", "torchreps.learners"),
        ("def f():\n    from torchreps.envs import make", "torchreps.envs"),
    ],
)
def test_the_walker_sees_the_edges_it_must_forbid(tmp_path, source, expected):
    """The check above would catch a module-level, relative or function-level import."""
    path = tmp_path / "mod.py"
    path.write_text(source)
    assert expected in imports_of("torchreps.models.mod", path)
