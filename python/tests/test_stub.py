"""The type stub (pinhole.pyi, installed as pinhole/__init__.pyi) names what the module has."""

import ast
from pathlib import Path

import pinhole


def stub_tree():
    path = Path(pinhole.__file__).with_name("__init__.pyi")
    assert path.is_file(), f"no type stub next to {pinhole.__file__}"
    assert path.with_name("py.typed").is_file(), "no py.typed marker"
    return ast.parse(path.read_text())


def public(names):
    return {n for n in names if not n.startswith("_") or n in ("__enter__", "__exit__", "__iter__", "__next__", "__array_interface__")}


def test_stub_and_module_name_the_same_things():
    tree = stub_tree()
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef) and not n.name.startswith("_")}
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert set(pinhole.__all__) == set(classes) | functions | {"__version__", "LAYOUT_VERSION"}
    for name, node in classes.items():
        runtime = getattr(pinhole, name)
        if issubclass(runtime, BaseException):
            assert issubclass(runtime, pinhole.Error) or runtime is pinhole.Error
            continue
        stubbed = public(n.name for n in node.body if isinstance(n, ast.FunctionDef))
        present = public(vars(runtime))
        assert stubbed == present, f"{name}: only in the stub {stubbed - present}, only at runtime {present - stubbed}"
