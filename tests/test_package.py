"""The package's shape: no import cycle, a CLI that only talks to the public API, and a
documented API on the top-level package."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import holostream

PACKAGE = Path(holostream.__file__).parent
ENGINE = ("holostream.store", "holostream.raycast", "holostream.hw", "holostream.outputs")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules ``name`` imports, anywhere in the file (also in functions)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1]
                                + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name and t != "holostream":
                found.add(t)
    return found


def test_no_import_cycle() -> None:
    """Module-level and function-level imports together form no cycle (a function-level
    import that closes a cycle only hides it)."""
    modules = _modules()
    graph = {n: _imports(n, p, set(modules)) for n, p in modules.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle = stack[stack.index(m):] + [m]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_cli_imports_only_the_api() -> None:
    modules = _modules()
    for name, path in modules.items():
        if name.startswith("holostream.cli"):
            bad = sorted(m for m in _imports(name, path, set(modules))
                         if m.startswith(ENGINE))
            assert not bad, f"{name} imports {bad}"


def test_every_module_imports_alone() -> None:
    names = sorted(n for n in _modules() if not n.endswith("__main__"))
    code = "import importlib, sys\nfor n in sys.argv[1:]:\n    importlib.import_module(n)\n"
    from concurrent.futures import ThreadPoolExecutor

    def run(name: str) -> subprocess.CompletedProcess:
        # a fresh interpreter each: an import that works only after another fails here
        return subprocess.run([sys.executable, "-c", code, name], capture_output=True,
                              text=True, timeout=300)

    with ThreadPoolExecutor(4) as pool:
        for name, r in zip(names, pool.map(run, names), strict=True):
            assert r.returncode == 0, f"{name}: {r.stderr.strip().splitlines()[-1:]}"


def test_public_api_is_documented() -> None:
    for name in ("ingest", "gradient", "classify", "render", "export", "composite", "view",
                 "plan", "expose"):
        fn = getattr(holostream, name)
        assert fn.__module__ == "holostream.api" and len(fn.__doc__ or "") > 80, name
    r = subprocess.run([sys.executable, "-c", "import holostream as h; help(h.render)"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "classify_params" in r.stdout


def test_reading_parameters_and_ingesting_do_not_load_numba() -> None:
    """numba (and the compiled kernels) load only where a stage computes with them: the
    parameter layer and the ingest stay light (the ingest planner measures the process's
    base memory, which numba would raise by tens of MiB)."""
    code = ("import sys, holostream.params, holostream.store.ingest, holostream.api; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_the_command_line_parser_does_not_load_the_output_modules() -> None:
    """Every command builds the whole parser; the output commands' choice lists (formats,
    filters, tones, displays) are fetched on first use, so a render or an ingest does not
    import holostream.outputs (Pillow, tifffile: ~0.25 s of a cold process), while the
    export command still lists and checks them (docs/perf-notes.md, issue 16)."""
    code = ("import sys; from holostream.cli import build_parser; p = build_parser(); "
            "p.parse_args(['render', 's.zarr', '-o', 'f.zarr']); "
            "print('holostream.outputs' in sys.modules, 'PIL' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False False"
    code = ("from holostream.cli import build_parser; "
            "print(build_parser().parse_args(['export', 'f.zarr', '-o', 'o', '--format', 'png',"
            " '--display', '16in', '--filter', 'box']).display)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "16in"
    r = subprocess.run([sys.executable, "-m", "holostream.cli", "export", "f.zarr", "-o", "o",
                        "--format", "png", "--display", "nope"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "'portrait', '16in', '32in'" in r.stderr
    r = subprocess.run([sys.executable, "-m", "holostream.cli", "export", "--help"],
                       capture_output=True, text=True)
    assert "one of png, tiff, separations" in r.stdout
