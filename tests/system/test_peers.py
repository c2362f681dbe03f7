"""tests/peers.py: a missing real peer skips locally and fails under CI=true, naming the peer."""

from __future__ import annotations

import os
import subprocess
import sys

from project_files import ROOT

TEST = '''
from peers import need_module, need_program

def test_needs_a_program():
    need_program("dancer-no-such-program", "no-such-package")

def test_needs_a_module():
    need_module("dancer_no_such_module", "pip install nothing")

def test_needs_nothing():
    need_program("sh", "dash")
'''


def _pytest(tmp_path, ci):
    (tmp_path / "test_missing.py").write_text(TEST)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "-p", "no:randomly",
                           str(tmp_path / "test_missing.py")], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)


def test_without_ci_a_missing_peer_skips(tmp_path):
    out = _pytest(tmp_path, None)
    assert out.returncode == 0, out.stdout
    assert "1 passed, 2 skipped" in out.stdout
    assert "real peer missing: dancer-no-such-program (apt-get install no-such-package)" in out.stdout
    assert "real peer missing: Python module dancer_no_such_module (pip install nothing)" in out.stdout


def test_under_ci_a_missing_peer_fails_naming_it(tmp_path):
    for ci in ("true", "1"):
        out = _pytest(tmp_path, ci)
        assert out.returncode == 1, out.stdout
        assert "2 failed, 1 passed" in out.stdout, out.stdout
        assert "real peer missing: dancer-no-such-program" in out.stdout
        assert "real peer missing: Python module dancer_no_such_module" in out.stdout
    assert _pytest(tmp_path, "false").returncode == 0
