"""The tree shows the architecture: the library never imports its jobs or the models, nor torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _modules(package: str) -> list[str]:
    root = REPO / package
    return sorted(".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__") for p in root.rglob("*.py"))


def test_clear_data_imports_neither_torch_nor_transformers():
    """Every clear_data module, imported in a fresh interpreter, loads neither (they stay in clear_models)."""
    code = ("import importlib, sys\n"
            f"for m in {_modules('clear_data')!r}:\n    importlib.import_module(m)\n"
            "print(sorted(n for n in ('torch', 'transformers') if n in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_the_cli_parser_loads_without_torch():
    """Building every subcommand's parser stays light: `clear-data sql` answers in well under a second."""
    code = ("import sys\nfrom pipelines.cli import build_parser\nbuild_parser()\n"
            "print(sorted(n for n in ('torch', 'transformers', 'polars', 'duckdb') if n in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_dependencies_point_one_way():
    """pipelines → clear_data, clear_models; clear_models → clear_data; clear_data → neither."""
    forbidden = {"clear_data": ("pipelines", "clear_models", "torch", "transformers"), "clear_models": ("pipelines",)}
    bad = []
    for package, names in forbidden.items():
        for path in (REPO / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                targets = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                bad += [f"{path.relative_to(REPO)} imports {t}" for t in targets if t.split(".")[0] in names]
    assert not bad, bad


def test_no_module_over_400_lines():
    long = [f"{p.relative_to(REPO)}: {n}" for p in REPO.glob("*/**/*.py") if ".venv" not in p.parts
            and (n := len(p.read_text().splitlines())) > 400]
    assert not long, long
