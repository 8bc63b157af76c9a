"""The layers of docs/architecture.md are enforced: a deliberate violation of each rule
fails ``lint-imports``.

Each case runs lint-imports, with this repository's own ``[tool.importlinter]`` settings,
on a mirror of the package tree (every module present, empty) in which one import has
been added. The mirror keeps each run to a fraction of a second; ``.ci/run`` lints the
real tree.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tomllib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("acquisition", "trigger", "inference", "global_server")
LINT_IMPORTS = pathlib.Path(sys.executable).with_name("lint-imports")
CONTRACTS = {
    c["name"]: c for c in tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
}


def _contract(words: str) -> str:
    """The one contract whose name starts with ``words``."""
    (name,) = [n for n in CONTRACTS if n.startswith(words)]
    return name


LAYER1 = _contract("Layer 1: geometry and trigger")
PROTOCOL = _contract("Layer 1: global_server.protocol")
INDEPENDENT = _contract("Layer 1 modules are independent")
LAYERS = _contract("Layers 4 > 3 > 2 > 1")
EMULATORS = _contract("Emulators serve")


@pytest.fixture(scope="module")
def mirror_template(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("mirror")
    for package in PACKAGES:
        for source in (REPO / package).rglob("*.py"):
            target = root / source.relative_to(REPO)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text("")
    shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
    shutil.copytree(REPO / "tools", root / "tools", ignore=shutil.ignore_patterns("__pycache__"))
    return root


@pytest.fixture
def mirror(mirror_template: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    root = tmp_path / "repo"
    shutil.copytree(mirror_template, root)
    return root


def _add(root: pathlib.Path, module: str, statement: str = "") -> None:
    """Create ``module`` (a dotted name; packages on the way get an __init__) with ``statement``."""
    parts = module.split(".")
    for i in range(1, len(parts)):
        init = root.joinpath(*parts[:i], "__init__.py")
        if not init.exists():
            init.parent.mkdir(parents=True, exist_ok=True)
            init.write_text("")
    path = root.joinpath(*parts[:-1], parts[-1] + ".py")
    package = root.joinpath(*parts, "__init__.py")
    target = package if package.exists() else path
    target.write_text(target.read_text() + statement + "\n" if target.exists() else statement + "\n")


def _lint(root: pathlib.Path) -> tuple[int, str]:
    env = {**os.environ, "PYTHONPATH": str(root), "COLUMNS": "250"}
    done = subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=60
    )
    return done.returncode, " ".join((done.stdout + done.stderr).split())


def test_the_mirror_passes_as_the_tree_does(mirror: pathlib.Path) -> None:
    status, output = _lint(mirror)
    assert status == 0, output
    assert f"{len(CONTRACTS)} kept, 0 broken" in output


# (module that gets the import, the import, new modules it needs, contracts it breaks)
VIOLATIONS = [
    ("inference.geometry.camera", "import acquisition.rigfile", [], [LAYER1]),
    ("inference.geometry.camera", "import inference.model", ["inference.model"], [LAYER1]),
    ("inference.geometry.camera", "import global_server.session", ["global_server.session"], [LAYER1, LAYERS]),
    ("inference.geometry.camera", "import global_server.cli", [], [LAYER1, LAYERS]),
    ("inference.geometry.camera", "import global_server.protocol", [], [LAYER1, INDEPENDENT]),
    ("inference.geometry.camera", "import trigger.protocol", [], [LAYER1, INDEPENDENT]),
    ("trigger.protocol", "import inference.geometry.camera", [], [LAYER1, INDEPENDENT, LAYERS]),
    # The example: a trigger module importing a new global_server.session.
    ("trigger.protocol", "import global_server.session", ["global_server.session"], [LAYER1, LAYERS]),
    ("trigger.protocol", "import acquisition.rigfile", [], [LAYER1, LAYERS]),
    ("global_server.protocol", "import global_server.cli", [], [PROTOCOL]),
    ("global_server.protocol", "import global_server.session", ["global_server.session"], [PROTOCOL]),
    ("global_server.protocol", "import acquisition.rigfile", [], [PROTOCOL]),
    ("global_server.protocol", "import inference.geometry", [], [PROTOCOL, INDEPENDENT]),
    ("global_server.protocol", "import trigger.protocol", [], [PROTOCOL, INDEPENDENT]),
    ("acquisition.rigfile", "import inference.model", ["inference.model"], [LAYERS]),
    ("acquisition.rigfile", "import global_server.cli", [], [LAYERS]),
    ("inference.model", "import global_server.session", ["global_server.session"], [LAYERS]),
    ("acquisition.studio.render", "import trigger.emulators.agilent33120a", [], [EMULATORS]),
]


@pytest.mark.parametrize(
    ("module", "statement", "new", "broken"), VIOLATIONS, ids=[f"{m}: {s}" for m, s, _, _ in VIOLATIONS]
)
def test_each_violation_fails_lint_imports(
    mirror: pathlib.Path, module: str, statement: str, new: list[str], broken: list[str]
) -> None:
    for name in [*new, module]:
        _add(mirror, name)
    _add(mirror, module, statement)
    status, output = _lint(mirror)
    assert status == 1, output
    for name in CONTRACTS:
        expected = "BROKEN" if name in broken else "KEPT"
        assert f"{name} {expected}" in output, f"{name}: expected {expected}\n{output}"


ALLOWED = [
    ("acquisition.studio.render", "import inference.geometry.camera"),
    ("acquisition.rigfile", "import global_server.protocol"),
    ("acquisition.rigfile", "import trigger.protocol"),
    ("inference.model", "import acquisition.rigfile"),
    ("inference.model", "import global_server.protocol"),
    ("global_server.cli.sim_cmd", "import inference.model"),
    ("global_server.session", "import global_server.protocol"),
    ("inference.geometry.camera", "import inference.geometry.rig"),
]


def test_what_the_layers_allow_passes(mirror: pathlib.Path) -> None:
    _add(mirror, "global_server.protocol", "import msgpack")
    for module, statement in ALLOWED:
        _add(mirror, module, statement)
    status, output = _lint(mirror)
    assert status == 0, output
    assert f"{len(CONTRACTS)} kept, 0 broken" in output
