"""make setup on a machine missing a prerequisite: one line saying what and how."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOLS = ["bash", "mkdir", "dirname", "cat", "sha256sum", "cut", "find", "sort", "grep", "env", "uname"]


def _bin_without(tmp_path, missing):
    d = tmp_path / "bin"
    d.mkdir()
    wanted = TOOLS + ["cmake", "cc", "gcc", "c++", "g++", "make"]
    for tool in wanted:
        if tool in missing:
            continue
        src = shutil.which(tool)
        if src:
            os.symlink(src, d / tool)
    if "python3.11" not in missing:
        os.symlink(sys.base_prefix + "/bin/python3.11" if os.path.exists(sys.base_prefix + "/bin/python3.11")
                   else shutil.which("python3"), d / "python3.11")
    return d


@pytest.mark.parametrize("missing, words", [
    (["cmake"], "cmake not found"),
    (["cc", "gcc"], "no C compiler found"),
    (["c++", "g++"], "no C++ compiler found"),
    (["make"], "make not found"),
    (["python3.11"], "Python 3.11 not found"),
])
def test_missing_prerequisite_is_named_in_one_line(tmp_path, missing, words):
    path = _bin_without(tmp_path, missing)
    env = {"PATH": str(path), "HOME": str(tmp_path), "ERA_VENV": str(tmp_path / "venv")}
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], env=env, capture_output=True,
                          text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("setup: error: ") and words in lines[0], lines[0]
    assert not (tmp_path / "venv").exists()  # stopped before doing anything
