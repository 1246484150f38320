"""The package README's examples run as written (from the repository root, as the README assumes)."""

from __future__ import annotations

import ast
import re
import subprocess
import sys

import pytest

import biequi
from conftest import ROOT


@pytest.mark.skipif(biequi.embedded_weights() is None, reason="this build embeds no model; the README uses it")
def test_readme_examples_run():
    pytest.importorskip("distributed", reason="dask.distributed is not installed; the README's Dask example needs it")
    readme = (ROOT / "crates" / "biequi-py" / "README.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)```", readme, flags=re.S))
    assert "register_many" in code and "LocalCluster" in code
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    ratios = ast.literal_eval(run.stdout.strip().splitlines()[-1])
    assert len(ratios) == 2 and ratios[0] == ratios[1] > 0
