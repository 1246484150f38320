"""The installed wheel is a typed package: a private native module behind the facade, stubs and
py.typed shipped, every public name documented and resolvable."""

from __future__ import annotations

import inspect
import re
import typing
from pathlib import Path

import biequi


def test_layout_and_typing_markers():
    pkg = Path(biequi.__file__).parent
    assert (pkg / "py.typed").is_file()
    assert (pkg / "_biequi.pyi").is_file()
    assert biequi._biequi.__name__ == "biequi._biequi"
    assert isinstance(biequi.__version__, str) and biequi.__version__


def test_public_names_are_documented_and_typed():
    for name in biequi.__all__:
        obj = getattr(biequi, name)
        assert inspect.getdoc(obj), f"{name} has no docstring"
    for fn in [biequi.Registrar.__init__, biequi.Registrar.register, biequi.read_point_cloud, biequi.register]:
        hints = typing.get_type_hints(fn)
        assert "return" in hints, fn
    stub = (Path(biequi.__file__).parent / "_biequi.pyi").read_text()
    for name in ["class Registrar", "def register", "def read_point_cloud", "def embedded_weights"]:
        assert name in stub


def test_quoted_defaults_come_from_the_engine():
    # Docstrings and the package README quote defaults as ``NAME`` = value; each must be the engine's.
    from conftest import ROOT

    quoted = re.compile(r"``([A-Z_]+)`` = (\d+(?:\.\d+)?)")
    texts = {"Registrar docstring": inspect.getdoc(biequi.Registrar) or ""}
    texts["crates/biequi-py/README.md"] = (ROOT / "crates" / "biequi-py" / "README.md").read_text()
    for where, text in texts.items():
        for name, value in quoted.findall(text):
            assert getattr(biequi, name) == float(value), f"{where} quotes {name} = {value}, the engine's is {getattr(biequi, name)}"
    found = {name for name, _ in quoted.findall(texts["Registrar docstring"])}
    assert {"VERIFY_HYPOTHESES", "REFINE_ITERATIONS", "TRAINING_POINT_LIMIT", "SECOND_LOOK_BELOW"} <= found
