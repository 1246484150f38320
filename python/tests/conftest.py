"""Shared fixtures of the reference tests."""
import importlib.machinery
import importlib.util
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


@pytest.fixture(scope="module")
def script(request):
    """The module of `scripts/<name>` (a Python script without the .py suffix); `name` is the test module's
    `SCRIPT_NAME`."""
    name = request.module.SCRIPT_NAME
    loader = importlib.machinery.SourceFileLoader(name.replace("-", "_"), str(SCRIPTS / name))
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(loader.name, loader))
    loader.exec_module(module)
    return module
