"""The package's public surface: every module is importable by its own name."""

import importlib
import importlib.util
import pkgutil
import types

import apnjax


def _module_names():
    for info in pkgutil.walk_packages(apnjax.__path__, prefix="apnjax."):
        if info.name != "apnjax.__main__":
            yield info.name


def test_every_module_is_reachable_by_its_name_and_not_shadowed():
    names = list(_module_names())
    assert "apnjax.training" in names and "apnjax.optimal.hamilton_jacobi" in names
    for name in names:
        module = importlib.import_module(name)
        assert isinstance(module, types.ModuleType), name
        parent, _, child = name.rpartition(".")
        # The parent's attribute of that name is the module itself, not a function that
        # the package exports under the same name.
        assert getattr(importlib.import_module(parent), child) is module, name


def test_the_exported_functions_keep_their_names():
    assert callable(apnjax.train) and callable(apnjax.evaluate)
    assert callable(apnjax.optimal.hj) and callable(apnjax.optimal.certified)
    assert apnjax.train is apnjax.training.train
    assert apnjax.evaluate is apnjax.evaluation.evaluate


# The layers of the README's "Architecture" section, lowest first: a module imports only
# modules of its own layer or below.
LAYERS = (
    ("apnjax._checks", "apnjax._pytree", "apnjax.sharding"),
    ("apnjax.fields", "apnjax.obstacles"),
    ("apnjax.dynamics",),
    ("apnjax.env",),
    ("apnjax.presets", "apnjax.gym", "apnjax.gymnax"),
    ("apnjax.agents",),
    ("apnjax.config",),
    ("apnjax.training", "apnjax.storage"),
    ("apnjax.evaluation", "apnjax.refinement", "apnjax.polishing", "apnjax.optimal",
     "apnjax.baselines"),
    ("apnjax.analysis", "apnjax.plot", "apnjax.curve_log", "apnjax.noise_comparison"),
    ("apnjax.figures", "apnjax.reproduce"),
    ("apnjax.cli", "apnjax.__main__"),
)


def _layer(name: str) -> int:
    for level, members in enumerate(LAYERS):
        if any(name == member or name.startswith(member + ".") for member in members):
            return level
    raise AssertionError(f"{name} is in no layer of LAYERS")


def _imports(path):
    import ast

    tree = ast.parse(path.read_text())
    # Imports for type annotations only (under `if TYPE_CHECKING:`) are no runtime dependency.
    for guard in [n for n in ast.walk(tree) if isinstance(n, ast.If)
                  and isinstance(n.test, ast.Name) and n.test.id == "TYPE_CHECKING"]:
        guard.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("apnjax"):
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                # "from apnjax import env" names a module; "from apnjax.env import step" not.
                yield candidate if importlib.util.find_spec(node.module) and _is_module(
                    candidate) else node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("apnjax"))


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def test_every_import_follows_the_layers():
    import pathlib

    root = pathlib.Path(apnjax.__file__).parent
    for path in root.rglob("*.py"):
        name = ".".join(("apnjax",) + path.relative_to(root).with_suffix("").parts)
        name = name.removesuffix(".__init__")
        if name == "apnjax":
            continue  # the package's front door re-exports from every layer
        for imported in _imports(path):
            if imported == "apnjax":
                continue
            assert _layer(imported) <= _layer(name), f"{name} imports {imported} from above"
