"""Where the numba kernels are cached when NUMBA_CACHE_DIR is not set (engine/__init__.py)."""

from __future__ import annotations

import os
import subprocess
import sys

from project_files import ROOT

CODE = ("import os, numba, engine, engine.sampler as s; s.warm_up();"
        "print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)")


def _run(tmp_path, env_extra, code=CODE):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_without_numba_cache_dir_the_checkout_holds_the_cache(tmp_path):
    env_dir, config_dir = _run(tmp_path, {})
    assert env_dir == config_dir == str(ROOT / ".numba_cache")  # not a home or machine path
    assert any(p.name.startswith("sampler.") for p in (ROOT / ".numba_cache").rglob("*.nbi"))


def test_numba_imported_first_still_gets_the_fallback(tmp_path):
    code = "import numba; " + CODE.replace("import os, numba, ", "import os, ")
    env_dir, config_dir = _run(tmp_path, {}, code)
    assert env_dir == config_dir == str(ROOT / ".numba_cache")


def test_a_set_numba_cache_dir_is_kept(tmp_path):
    env_dir, config_dir = _run(tmp_path, {"NUMBA_CACHE_DIR": str(tmp_path / "nc")})
    assert env_dir == config_dir == str(tmp_path / "nc")
    assert list((tmp_path / "nc").rglob("*.nbi"))
