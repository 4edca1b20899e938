"""The package layout: imports point down the layers, no cycles, no private names across modules, and no
function-level import of our own modules except the command line's lazy ones."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "src" / "maskcontrol"
# Each subpackage and what it may import (besides itself and the root utilities errors, files, padding).
MAY_IMPORT = {
    "motion": set(),
    "data": {"motion"},
    "models": {"motion"},
    "generation": {"motion", "models"},
    "training": {"motion", "data", "models", "generation"},
    "eval": {"motion", "data", "models", "generation", "training"},
    "apps": {"motion", "data", "models", "generation", "training", "eval"},
}
ROOT_UTILITIES = {"errors", "files", "padding", "progress"}
LAZY_IMPORTS_ALLOWED = {"apps/cli.py"}  # the CLI imports each command's code when it runs (start-up time)


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE)
        name = ".".join(("maskcontrol", *relative.with_suffix("").parts)).removesuffix(".__init__")
        yield path, relative, name, ast.parse(path.read_text())


def layer_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imported(tree: ast.AST):
    """(module, names, node) of every `from maskcontrol... import` and `import maskcontrol...`."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("maskcontrol"):
            yield node.module, [alias.name for alias in node.names], node
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("maskcontrol"):
                    yield alias.name, [], node


def test_imports_point_down_the_layers():
    wrong = []
    for _, relative, name, tree in modules():
        own = layer_of(name)
        for module, _names, node in imported(tree):
            target = layer_of(module)
            if target in ROOT_UTILITIES or target == own or own in ROOT_UTILITIES | {"__main__"}:
                continue
            if own in MAY_IMPORT and target not in MAY_IMPORT[own]:
                wrong.append(f"{relative}:{node.lineno} imports {module}")
    assert not wrong, wrong


def test_no_private_names_cross_modules():
    wrong = []
    for _, relative, _, tree in modules():
        for module, names, node in imported(tree):
            wrong += [f"{relative}:{node.lineno} {module}.{n}" for n in names if n.startswith("_")]
    assert not wrong, wrong


def test_no_function_level_imports_of_our_modules():
    wrong = []
    for _, relative, _, tree in modules():
        if str(relative) in LAZY_IMPORTS_ALLOWED:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                for module, _, inner in imported(node):
                    wrong.append(f"{relative}:{inner.lineno} imports {module} inside {node.name}()")
    assert not wrong, wrong


def test_no_import_cycles():
    graph: dict[str, set[str]] = {}
    names = set()
    for _, _, name, tree in modules():
        names.add(name)
        targets = set()
        for module, imported_names, _ in imported(tree):
            targets.add(module)
            targets.update(f"{module}.{n}" for n in imported_names)  # `from package import module`
        graph[name] = targets
    graph = {name: {t for t in targets if t in names and t != name} for name, targets in graph.items()}
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path[path.index(nxt) :], nxt]))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


def run_python(code: str) -> subprocess.CompletedProcess:
    """`code` run by a fresh interpreter (nothing imported yet), its output captured; fails if it fails."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)


def test_public_api_is_importable_and_lazy():
    import maskcontrol

    assert maskcontrol.MaskControlPipeline.__name__ == "MaskControlPipeline"
    assert callable(maskcontrol.load_control)
    assert set(maskcontrol.__all__) >= {"MaskControlPipeline", "InputError"}
    code = (
        "import sys, maskcontrol; from maskcontrol.apps.cli import build_parser; build_parser(); "
        "print('torch' in sys.modules)"
    )
    assert (
        run_python(code).stdout.strip() == "False"
    )  # `import maskcontrol` and the CLI's parser load no torch


def test_a_bad_length_answers_without_loading_torch():
    code = (
        "import sys\nfrom maskcontrol.apps.cli import main\n"
        "code = main(['generate', 'a person walks', '--length', '5', '--out', 'never_written'])\n"
        "print(code, 'torch' in sys.modules)\n"
    )
    result = run_python(code)
    assert result.stdout.split() == ["2", "False"]
    assert "outside 40..196 frames" in result.stderr


def test_the_generation_path_imports_neither_matplotlib_nor_scipy():
    # Both cost 0.3-0.5 s of every `maskcontrol generate` (the time-to-result goal): the top view is drawn
    # with Pillow and the motion filters are numpy. Library modules import at the top, so importing the
    # modules of the path (generation, rig solve, folder writing, rendering, features) is what a run imports.
    code = (
        "import sys\n"
        "import maskcontrol.apps.folders, maskcontrol.generation.pipeline, maskcontrol.motion.render\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'scipy'}))\n"
    )
    assert run_python(code).stdout.strip() == "[]"
