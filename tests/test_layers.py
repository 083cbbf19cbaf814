"""The layers of app/ (app/__init__.py) import one way: no module imports from a layer above its
own.  The contract is pyproject.toml's [tool.importlinter] (`make lint` runs lint-imports on it);
here grimp, the import graph import-linter is built on, checks the same layers, and a planted
upward import shows that the check bites."""

import tomllib
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _contracts() -> dict[str, dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {contract["id"]: contract for contract in config["contracts"]}


def _layers() -> list[grimp.Layer]:
    layers = []
    for expression in _contracts()["layers"]["layers"]:
        independent = "|" in expression
        names = {name.strip() for name in expression.replace("|", ":").split(":")}
        layers.append(grimp.Layer(*sorted(names), independent=independent))
    return layers


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("app", "workers", include_external_packages=True)


def _illegal(graph) -> list[str]:
    """Each pair of layers with an import against the grain, and one chain of it."""
    found = graph.find_illegal_dependencies_for_layers(layers=_layers())
    return sorted(f"{d.importer} -> {d.imported}: " + " -> ".join(next(iter(d.routes)).heads) for d in found)


def _forbidden_in_physics(graph) -> list[str]:
    forbidden = set(_contracts()["pure-physics"]["forbidden_modules"])
    return sorted(
        f"{module} imports {imported}"
        for module in graph.find_descendants("app.physics") | {"app.physics"}
        for imported in graph.find_modules_directly_imported_by(module)
        if imported.split(".")[0] in forbidden
    )


def test_every_module_of_app_is_in_a_layer(graph):
    """A new folder or module at app/'s top must be given its layer, or no contract sees it."""
    named = {name for layer in _layers() for name in layer.module_tails}
    for module in graph.find_children("app"):
        if module in {"app.console"}:  # the console's static files: no Python
            continue
        assert module in named, f"{module} is in no layer of pyproject.toml's contract"


def test_no_module_imports_from_a_layer_above_its_own(graph):
    assert _illegal(graph) == []


@pytest.mark.parametrize(
    ("importer", "imported"),
    [
        ("app.store.tables", "app.api.schemas"),  # rows to response shapes belong to the web layer
        ("app.store.blockstore", "app.service.precompute"),
        ("app.settings", "app.service.keys"),
        ("app.physics.beam", "app.store.db"),
        ("app.service.queries", "workers.runner"),
        ("app.formats.inputs", "app.store.tables"),  # siblings, independent
        ("workers.tasks", "app.api.main"),  # siblings, independent
    ],
)
def test_an_upward_import_breaks_the_layers(graph, importer, imported):
    graph.add_import(importer=importer, imported=imported, line_number=1, line_contents="planted")
    try:
        assert _illegal(graph) != []
    finally:
        graph.remove_import(importer=importer, imported=imported)


def test_the_physics_imports_no_web_database_or_validation_library(graph):
    assert _forbidden_in_physics(graph) == []


@pytest.mark.parametrize("library", ["fastapi", "sqlalchemy", "pydantic"])
def test_a_planted_library_import_in_the_physics_is_seen(graph, library):
    graph.add_import(importer="app.physics.dae", imported=library, line_number=1, line_contents="x")
    try:
        assert _forbidden_in_physics(graph) == [f"app.physics.dae imports {library}"]
    finally:
        graph.remove_import(importer="app.physics.dae", imported=library)
