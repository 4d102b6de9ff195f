"""The rules of the house (DESIGN.md, "Layout"), checked on the source tree itself: packages whose
__init__ only names, no private names across modules, no import circles, `controller` never
importing `sim`, modules of a readable size that say what they are for, and light imports."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "sim")
MAX_LINES = 650
MAX_TOP_LEVEL_MODULES = 12


def _modules(package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of a top-level package."""
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


ALL = {name: path for package in PACKAGES for name, path in _modules(package).items()}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module an ImportFrom names (relative imports resolved against `module`)."""
    if not node.level:
        return node.module or ""
    is_package = ALL[module].name == "__init__.py"
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import anywhere in the module."""
    out = []
    for node in ast.walk(_tree(ALL[module])):
        if isinstance(node, ast.Import):
            out += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append((_resolve(module, node), [alias.name for alias in node.names], node.lineno))
    return out


def _own(target: str) -> str | None:
    """The project module an import refers to (the longest known prefix), None if foreign."""
    parts = target.split(".")
    for k in range(len(parts), 0, -1):
        name = ".".join(parts[:k])
        if name in ALL:
            return name
    return None


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def test_no_module_imports_another_modules_private_names():
    found = []
    for module in ALL:
        for target, names, line in _imports(module):
            if _own(target) is None:
                continue
            for name in names:
                if _is_private(name):
                    found.append(f"{ALL[module].relative_to(ROOT)}:{line} imports {name} from {target}")
            if _is_private(target.split(".")[-1]):
                found.append(f"{ALL[module].relative_to(ROOT)}:{line} imports private module {target}")
    assert not found, "\n".join(found)


def test_reexport_shims_only_in_package_init():
    found = []
    for module, path in ALL.items():
        if path.name == "__init__.py":
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if "noqa: F401" in line:
                found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not found, "\n".join(found)


def test_package_init_holds_names_only():
    """An __init__.py has a docstring, imports and __all__ (controller's own may also define the
    lazy module __getattr__ that keeps `import controller` light)."""
    bad = []
    for module, path in ALL.items():
        if path.name != "__init__.py" or module == "sim":
            continue
        tree = _tree(path)
        if ast.get_docstring(tree) is None:
            bad.append(f"{path.relative_to(ROOT)}: no docstring")
        names = None
        for node in tree.body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                continue
            if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["__all__"]:
                names = [e.value for e in node.value.elts]
                continue
            if module == "controller" and (isinstance(node, ast.FunctionDef) and node.name in ("__getattr__", "__dir__")
                                           or isinstance(node, ast.Assign)
                                           and [getattr(t, "id", None) for t in node.targets] == ["_LAZY"]):
                continue
            bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {type(node).__name__} is more than a name")
        if names is None:
            bad.append(f"{path.relative_to(ROOT)}: no __all__")
    assert not bad, "\n".join(bad)


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in ALL}
    for module in ALL:
        for target, names, _ in _imports(module):
            own = _own(target)
            if own is None:
                continue
            # `from package import module` imports the module, and runs the package's __init__
            # first: both are dependencies.
            graph[module].update(f"{own}.{n}" for n in names if f"{own}.{n}" in ALL)
            if own != module:
                graph[module].add(own)
    return graph


def test_no_import_circles():
    """Also imports inside functions: a lazy import is still a dependency, and a lower layer never
    imports a higher one (a module never imports its own package's __init__)."""
    graph = _graph()
    cycles = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    assert not cycles, "\n".join(cycles)


def test_controller_never_imports_sim():
    found = [f"{ALL[m].relative_to(ROOT)}:{line} imports {target}"
             for m in ALL if m.split(".")[0] == "controller"
             for target, _, line in _imports(m) if target.split(".")[0] == "sim"]
    assert not found, "\n".join(found)


def test_modules_are_readable_units():
    top = [p for p in (ROOT / "controller").glob("*.py") if p.name != "__init__.py"]
    assert len(top) <= MAX_TOP_LEVEL_MODULES, f"{len(top)} modules directly in controller/: {sorted(p.name for p in top)}"
    problems = []
    for module, path in ALL.items():
        lines = path.read_text().count("\n")
        if lines > MAX_LINES:
            problems.append(f"{path.relative_to(ROOT)}: {lines} lines (split it by responsibility)")
        doc = ast.get_docstring(_tree(path))
        if module != "sim" and (not doc or not doc.strip().splitlines()[0].strip()):
            problems.append(f"{path.relative_to(ROOT)}: no docstring saying what the module is for")
    assert not problems, "\n".join(problems)


def test_tests_do_not_import_private_names():
    """Tests use the code's public names (DESIGN: tests do not poke private names)."""
    found = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in PACKAGES:
                found += [f"{path.relative_to(ROOT)}:{node.lineno} imports {a.name} from {node.module}"
                          for a in node.names if _is_private(a.name)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("heavy", ["matplotlib", "pymavlink", "rosbags", "mujoco", "sim"])
def test_import_controller_stays_light(heavy):
    code = ("import sys, controller; from controller import Gimbal, load_rig, Planner, Rig, DynamixelBus, "
            f"read_attitude_log; print({heavy!r} in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False", f"`import controller` imported {heavy}"


def test_public_import_paths_of_the_design_keep_working():
    code = "\n".join([
        "from controller.rotation import quat_multiply, euler_from_quat, look_at, slerp",
        "from controller.kinematics import Gimbal, UnreachableError",
        "from controller.config import load_rig, RigConfig, ConfigError",
        "from controller.planner import Planner, Limits, JointTrajectory, PlanReport, BoundWindow, UnreachableError",
        "from controller.dynamixel import DynamixelBus, BusError, BusTimeout, BusCRCError, ServoError, ModelMismatch",
        "from controller.rig import Rig",
        "from controller.stream import Streamer, Segment, StreamResult",
        "from controller.logs import read_attitude_log, AttitudeLog, LogError",
        "from controller.cli import main",
        "import controller",
        "assert controller.Planner is Planner and controller.DynamixelBus is DynamixelBus",
        "assert controller.read_attitude_log is read_attitude_log and controller.load_rig is load_rig",
    ])
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
