"""benchmarks/ is a package (issue 24): no sys.path edits, the old script paths forward, the README lists every script."""
import ast
import os
import re
import subprocess
import sys
from importlib.util import find_spec
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
GROUPS = ("paper", "validation", "speed", "experiments", "lib")
#: library modules without a command line (every other file of the groups is a script)
LIBRARY = {"lib/scenes.py", "lib/splishsplash.py", "lib/figure_verdicts.py"}


def _sys_path_edits(path: Path) -> list[int]:
    """Lines of ``path`` that change sys.path in code (strings, e.g. a child script's source, do not count)."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        target = None
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            target = node.func.value  # sys.path.insert(...), .append, .extend
        elif isinstance(node, (ast.Assign, ast.AugAssign)):
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
            target = target.value if isinstance(target, ast.Subscript) else target
        if (isinstance(target, ast.Attribute) and target.attr == "path" and isinstance(target.value, ast.Name)
                and target.value.id == "sys"):
            lines.append(node.lineno)
    return lines


def test_no_sys_path_edits_in_benchmarks_or_tests():
    found = {str(p.relative_to(ROOT)): n for d in (BENCH, ROOT / "tests") for p in sorted(d.rglob("*.py"))
             if (n := _sys_path_edits(p))}
    assert found == {}


def test_the_old_paths_forward_to_modules_that_exist():
    old = sorted(p for p in BENCH.glob("*.py") if p.name != "__init__.py")
    # the files of benchmarks/ before the package, and inverse_rheology.py (the path issue 25 names)
    assert len(old) + len(list(BENCH.glob("*.sh"))) == 26
    for p in old:
        mod = re.search(r'^MOVED_TO = "([\w.]+)"$', p.read_text(), re.M)
        assert mod, p.name
        assert find_spec(mod.group(1)) is not None, (p.name, mod.group(1))
        assert mod.group(1).rsplit(".", 1)[1] == p.stem.lstrip("_"), p.name
    for p in sorted(BENCH.glob("*.sh")):
        target = re.search(r'^exec bash "\$\(dirname "\$0"\)/(\w+/[\w.]+)" "\$@"$', p.read_text(), re.M)
        assert target and (BENCH / target.group(1)).is_file() and Path(target.group(1)).name == p.name, p.name


def test_the_readme_lists_every_script():
    readme = (ROOT / "README.md").read_text()
    scripts = [f"{g}/{p.name}" for g in GROUPS for p in sorted((BENCH / g).iterdir())
               if p.suffix in (".py", ".sh") and p.name != "__init__.py" and f"{g}/{p.name}" not in LIBRARY]
    assert len(scripts) >= 23
    missing = [s for s in scripts if not re.search(rf"^(python|bash) benchmarks/{re.escape(s)}\b", readme, re.M)]
    assert missing == []


@pytest.mark.parametrize("old, new", [("benchmarks/plot_fig4.py", "benchmarks/paper/plot_fig4.py")])
def test_an_old_path_runs_the_new_script_with_its_arguments(old, new, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    runs = [subprocess.run([sys.executable, str(ROOT / path), "--help"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=300) for path in (old, new)]
    assert [r.returncode for r in runs] == [0, 0], [r.stderr[-2000:] for r in runs]
    assert runs[0].stdout == runs[1].stdout and "--beta-scaling" in runs[0].stdout
    # an argument reaches the new script: its own one-line error names the bad value
    bad = subprocess.run([sys.executable, str(ROOT / old), "--out", "x.png", "--beta-scaling", "nope"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert bad.returncode == 2 and "nope" in bad.stderr
