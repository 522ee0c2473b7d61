"""The sim room imports no torch (ARCHITECTURE.md): only its LeRobot glue (config.py) touches lerobot."""

import ast
from pathlib import Path

import lerobot_refertrack.sim as sim

GLUE = {"config.py"}  # the EnvConfig subclass must import lerobot (which imports torch)


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in tree.body:  # module level only: evaluate.py imports lerobot's eval lazily, inside functions
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_sim_modules_do_not_import_torch_or_lerobot():
    files = sorted(Path(sim.__file__).parent.glob("*.py"))
    assert len(files) > 10
    for f in files:
        if f.name in GLUE:
            continue
        bad = _top_level_imports(f) & {"torch", "lerobot", "transformers"}
        assert not bad, f"{f.name} imports {bad} at module level"
