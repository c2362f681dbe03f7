"""The repository stands alone: nothing points outside it, and every document the code cites exists.

The project's specifications live in docs/ (contract, features, architecture, security,
performance-notes, audio-matters). A file citing docs/<name>.md must find it there, and a cited
section (`docs/features.md §3.3`, `docs/contract.md, "Dataset folder"`) must be in that document.
"""

from __future__ import annotations

import re

from project_files import ROOT, text_files

# Written in two parts so that this file does not match itself.
OUTSIDE = ("../" + "shared", "shared" + "/docs")

CITE = re.compile(r"docs/([A-Za-z0-9_.-]+\.md)")
SECTION = re.compile(r"docs/([A-Za-z0-9_.-]+\.md),? §(\d+(?:\.\d+)?)")
NAMED = re.compile(r"docs/([A-Za-z0-9_.-]+\.md),? \"([^\"]+)\"")


def test_the_project_files_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in text_files()}
    assert {"README.md", "pyproject.toml", "engine/features/stream.py", "docs/contract.md"} <= names


def test_nothing_points_outside_the_repository():
    hits = [f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
            for path, text in text_files().items()
            for n, line in enumerate(text.splitlines(), 1)
            if any(bad in line for bad in OUTSIDE)]
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


# A machine's home or work folder, or this checkout's own absolute path, written into a file (the
# dataset folder a model was trained from once went into its metadata as an absolute path).
MACHINE_PATH = re.compile("|".join(re.escape("/" + top + "/") for top in ("home", "Users", "root", "work")))  # in parts: not matching itself


def test_no_machine_paths_in_the_files_or_the_shipped_models():
    here = str(ROOT)
    hits = [f"{path.relative_to(ROOT)}:{n}: {line.strip()[:120]}"
            for path, text in text_files().items()
            for n, line in enumerate(text.splitlines(), 1)
            if here in line or MACHINE_PATH.search(line)]
    for model in sorted((ROOT / "models").glob("*.onnx")):  # the metadata a model carries out
        data = model.read_bytes()
        if here.encode() in data or MACHINE_PATH.search(data.decode("latin-1")):
            hits.append(f"{model.relative_to(ROOT)}: a machine path in its metadata")
    assert not hits, "machine paths:\n" + "\n".join(hits)


def test_every_cited_document_exists():
    missing = [f"{path.relative_to(ROOT)}:{n}: docs/{name}"
               for path, text in text_files().items()
               for n, line in enumerate(text.splitlines(), 1)
               for name in CITE.findall(line)
               if not (ROOT / "docs" / name).is_file()]
    assert not missing, "cited documents missing from docs/:\n" + "\n".join(missing)


def test_every_cited_section_exists():
    docs = {p.name: p.read_text(encoding="utf-8") for p in (ROOT / "docs").glob("*.md")}
    missing, checked = [], 0
    for path, text in text_files().items():
        for n, line in enumerate(text.splitlines(), 1):
            checked += len(SECTION.findall(line)) + len(NAMED.findall(line))
            for name, number in SECTION.findall(line):
                heading = re.compile(rf"^#+ {re.escape(number)}[. ]", re.M)
                if name in docs and not heading.search(docs[name]):
                    missing.append(f"{path.relative_to(ROOT)}:{n}: docs/{name} §{number}")
            for name, title in NAMED.findall(line):
                if name in docs and title not in docs[name]:
                    missing.append(f"{path.relative_to(ROOT)}:{n}: docs/{name} \"{title}\"")
    assert checked >= 10  # the code cites sections (features.md §3.3, contract.md "Dataset folder", ...)
    assert not missing, "cited sections not found:\n" + "\n".join(missing)


MAX_FUNCTION_LINES = 80  # a function longer than a screen is several ideas: name each step


def test_no_function_is_longer_than_a_screen():
    import ast
    long = []
    for path in sorted(p for d in ("engine", "export") for p in (ROOT / d).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.name} ({lines} lines)")
    assert not long, "split these into named steps:\n" + "\n".join(long)
