"""One place for each fact of the contract (engine/contract.py), and engine/ stands on its own.

Read as source, not run: every module of engine/ and export/ is tokenised. A contract name
(FPS, POSE_DIM, FEATURE_NAMES, ...) is assigned only in engine/contract.py; the literals that
spell those facts (66 pose floats, 22 joints, 44 100 Hz, 1470 samples, 30 frames per second in
arithmetic) appear nowhere else in code. engine/ imports neither torch nor export/, checked
over every module and, for a real import, in a child process that has no torch.
"""

from __future__ import annotations

import ast
import io
import subprocess
import sys
import tokenize
from pathlib import Path

from engine import contract
from project_files import ROOT

CONTRACT = ROOT / "engine" / "contract.py"
CONTRACT_NAMES = {"FPS", "FRAME_PERIOD_S", "SAMPLE_RATE", "HOP_SAMPLES", "JOINTS", "N_JOINTS", "POSE_DIM",
                  "FEATURE_NAMES", "BEAT_FEATURE_NAMES", "ALL_FEATURE_NAMES", "METADATA_KEY", "FORMAT_VERSION",
                  "REQUIRED_META", "OUTPUTS_HEAD", "DEFAULT_OSC_OUT", "DEFAULT_OSC_IN", "DEFAULT_VIEW",
                  "DEFAULT_OUT", "DEFAULT_IN", "N_POSE", "N_POSE_FLOATS", "TARGET_RATE", "MANIFEST_NAME",
                  "PARENT_NAMES", "MODES"}
ALWAYS_BANNED = {"66", "22", "44100", "44100.0", "1470"}  # pose floats, joints, Hz, samples per hop
FPS_LITERALS = {"30", "30.0"}  # banned next to arithmetic or as an fps argument
ARITH = {"/", "*", "//", "%"}


def code_modules() -> list[Path]:
    return sorted(p for d in ("engine", "export") for p in (ROOT / d).rglob("*.py") if p != CONTRACT)


def test_the_contract_module_imports_nothing_of_the_project():
    tree = ast.parse(CONTRACT.read_text())
    imported = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert all(isinstance(n, ast.ImportFrom) and n.module == "__future__" for n in imported)
    assert contract.POSE_DIM == contract.N_JOINTS * 3 == len(contract.JOINTS) * 3
    assert contract.HOP_SAMPLES * contract.FPS == contract.SAMPLE_RATE
    assert set(contract.PARENT_NAMES) == set(contract.JOINTS)
    assert contract.graph_names(2) == (["frame", "h0", "c0", "h1", "c1"],
                                       ["pi_logits", "mu", "sigma", "h0_out", "c0_out", "h1_out", "c1_out"])


def test_contract_names_are_assigned_only_in_the_contract_module():
    hits = []
    for path in code_modules():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
            for t in targets:
                for name in ast.walk(t):
                    if isinstance(name, ast.Name) and name.id in CONTRACT_NAMES and node.col_offset == 0:
                        hits.append(f"{path.relative_to(ROOT)}:{node.lineno}: {name.id}")
    assert not hits, "contract facts defined outside engine/contract.py:\n" + "\n".join(hits)


def _literal_hits(path: Path, root: Path = ROOT) -> list[str]:
    tokens = [t for t in tokenize.tokenize(io.BytesIO(path.read_bytes()).readline)
              if t.type not in (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)]
    hits = []
    for i, t in enumerate(tokens):
        if t.type != tokenize.NUMBER:
            continue
        value = t.string.replace("_", "")
        prev = tokens[i - 1].string if i else ""
        nxt = tokens[i + 1].string if i + 1 < len(tokens) else ""
        fps_use = value in FPS_LITERALS and (prev in ARITH or nxt in ARITH or
                                             (prev == "=" and "fps" in tokens[i - 2].string.lower()))
        shift = prev == "<<"  # 1 << 22 is a byte count
        if (value in ALWAYS_BANNED and not shift) or fps_use:
            hits.append(f"{path.relative_to(root)}:{t.start[0]}: {t.line.strip()}")
    return hits


def test_no_module_spells_a_contract_number():
    hits = [h for path in code_modules() for h in _literal_hits(path)]
    assert not hits, "use engine.contract (FPS, POSE_DIM, N_JOINTS, SAMPLE_RATE, HOP_SAMPLES):\n" + "\n".join(hits)


def test_the_literal_check_would_catch_one(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("x = poses.reshape(-1, 66)\nt = k / 30\ndef f(fps=30):\n    return 1 << 22\n")
    assert [h.split(":")[1] for h in _literal_hits(bad, tmp_path)] == ["1", "2", "3"]


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def test_no_engine_module_imports_torch_or_export():
    hits = [f"{p.relative_to(ROOT)}: {name}" for p in sorted((ROOT / "engine").rglob("*.py"))
            for name in _imports(p) if name.split(".")[0] in ("torch", "export", "onnx")]
    assert not hits, "engine/ must run without the training stack:\n" + "\n".join(hits)


def test_engine_has_no_import_cycle():
    graph = {}
    for p in sorted((ROOT / "engine").glob("*.py")):
        graph[f"engine.{p.stem}"] = {n for n in _imports(p) if n.startswith("engine.") and n != f"engine.{p.stem}"}
    state, cycles = {}, []

    def visit(node, path):
        state[node] = "open"
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                cycles.append(" -> ".join(path[path.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, path + [dep])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles in engine/:\n" + "\n".join(cycles)


PRELUDE = ("import sys\n"
           "class _Block:\n"
           "    def find_spec(self, name, path=None, target=None):\n"
           "        if name.split('.')[0] in ('torch', 'export', 'onnx'):\n"
           "            raise ImportError('blocked: ' + name)\n"
           "sys.meta_path.insert(0, _Block())\n")


ENGINE_MODULES = sorted(f"engine.{p.stem}" for p in (ROOT / "engine").glob("*.py") if p.stem != "__init__")


def test_every_engine_module_imports_without_torch():
    """One child process with torch, onnx and export/ made unimportable imports every engine module."""
    code = PRELUDE + (
        "import importlib, traceback\n"
        f"for name in {ENGINE_MODULES!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        print(f'{name}: {type(exc).__name__}: {exc}')\n")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and not run.stdout.strip(), run.stdout + run.stderr[-2000:]
    assert len(ENGINE_MODULES) > 20


def _needs_training_stack(name: str) -> bool:
    """'torch', 'onnx.helper', 'export.onnx.export', "pytest.importorskip('onnx')" -> True; 'onnxruntime' -> False."""
    import re
    return bool(re.search(r"\b(torch|onnx|export)\b(?!runtime)", name))


def test_the_training_stack_check_tells_them_apart():
    assert all(map(_needs_training_stack, ["torch", "onnx.helper", "export.onnx.export", "pytest.importorskip('onnx')"]))
    assert not any(map(_needs_training_stack, ["onnxruntime", "engine.model", "numpy"]))


def test_engine_tests_need_neither_torch_nor_export_to_be_collected():
    """tests/engine/ runs on an engine-only install: no module-level import of torch, onnx or export/
    (a test that compares against torch takes the torch fixtures, which skip without it)."""
    hits = []
    for path in sorted((ROOT / "tests" / "engine").glob("test_*.py")):
        for node in ast.parse(path.read_text()).body:
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Assign) and "importorskip" in ast.unparse(node.value):
                names = [ast.unparse(node.value)]
            hits += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                     if _needs_training_stack(n)]
    assert not hits, "\n".join(hits)
