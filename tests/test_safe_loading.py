"""Safe loading stays true (issue #9): no pickles from user files, safe YAML, no path escapes.

The source tree (the package, scripts/ and trainers/) is parsed with ``ast``, so comments
and docstrings that merely mention ``torch.load`` do not count, and calls are checked by
their keywords: every ``torch.load`` passes ``weights_only=True``, every ``np.load`` passes
``allow_pickle=False``, nothing calls ``yaml.load``/``unsafe_load``/``full_load`` or any
``pickle``/``dill``/``joblib``/``marshal``/``shelve`` loader.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from posenet_hybrid._paths import safe_join
from posenet_hybrid.errors import FormatError, PosenetError

ROOT = Path(__file__).resolve().parents[1]
TREES = ("posenet_hybrid", "scripts", "trainers")
UNSAFE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "marshal",
                  "shelve"}


def _sources():
    for tree in TREES:
        yield from sorted((ROOT / tree).rglob("*.py"))


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return ".".join(reversed(parts))


def _kw_is(call: ast.Call, name: str, value) -> bool:
    return any(k.arg == name and isinstance(k.value, ast.Constant) and k.value.value is value
               for k in call.keywords)


def find_unsafe(source: str, filename: str = "<src>") -> list[str]:
    """Unsafe loading calls / imports in Python ``source``: ``"file:line: what"`` strings."""
    out = []
    for node in ast.walk(ast.parse(source, filename)):
        where = f"{filename}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for m in mods:
                if m.split(".")[0] in UNSAFE_MODULES:
                    out.append(f"{where}: imports {m}")
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        last = name.rsplit(".", 1)[-1]
        if name == "torch.load" and not _kw_is(node, "weights_only", True):
            out.append(f"{where}: torch.load without weights_only=True")
        if name in ("np.load", "numpy.load") and not _kw_is(node, "allow_pickle", False):
            out.append(f"{where}: np.load without allow_pickle=False")
        if name.startswith("yaml.") and last in ("load", "load_all", "unsafe_load",
                                                  "unsafe_load_all", "full_load", "full_load_all"):
            out.append(f"{where}: {name} (use yaml.safe_load)")
        if name.split(".")[0] in UNSAFE_MODULES and last in ("load", "loads", "open", "Unpickler"):
            out.append(f"{where}: {name}")
        if last in ("read_pickle", "load_from_checkpoint") or _kw_is(node, "allow_pickle", True):
            out.append(f"{where}: {name} may unpickle")
    return out


def test_detector_catches_unsafe_calls():
    """The checker itself: each unsafe pattern is reported, the safe forms are not."""
    bad = ("import pickle\nimport torch, numpy as np, yaml\n"
           "torch.load(p)\ntorch.load(p, weights_only=False)\nnp.load(p)\n"
           "np.load(p, allow_pickle=True)\nyaml.load(s)\nyaml.full_load(s)\npickle.loads(b)\n")
    found = find_unsafe(bad)
    assert {int(f.split(":")[1]) for f in found} == {1, 3, 4, 5, 6, 7, 8, 9}, found
    good = ("import torch, numpy as np, yaml\ntorch.load(p, weights_only=True)\n"
            "np.load(p, allow_pickle=False)\nyaml.safe_load(s)\n# torch.load(p)\n"
            "'''np.load(p, allow_pickle=True)'''\n")
    assert find_unsafe(good) == []


def test_source_tree_has_no_unsafe_loading():
    problems = []
    n = 0
    for path in _sources():
        n += 1
        problems += find_unsafe(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    assert n > 50  # the scan saw the tree
    assert problems == [], "\n".join(problems)


def test_no_text_level_bypass():
    """Plain grep for the spellings the AST check could miss (e.g. built with getattr)."""
    hits = []
    for path in _sources():
        text = path.read_text(encoding="utf-8")
        for pat in ("allow_pickle=True", "yaml.load(", "yaml.unsafe_load", "pickle.load",
                    "weights_only=False", "yaml.Loader", "UnsafeLoader"):
            if pat in text:
                hits.append(f"{path.relative_to(ROOT)}: {pat}")
    assert hits == [], hits


# --------------------------------------------------------------------------- safe_join
def test_safe_join_accepts_relative_names(tmp_path):
    assert safe_join(tmp_path, "images/000001.png") == tmp_path / "images" / "000001.png"
    assert safe_join(tmp_path, "a..b.png") == tmp_path / "a..b.png"  # dots inside a name are fine
    assert safe_join(tmp_path / "not_yet", "x.png") == tmp_path / "not_yet" / "x.png"


@pytest.mark.parametrize("name", ["../x.png", "images/../../x.png", "/etc/passwd", "", "  ",
                                  "a\x00b", "..\\x.png", "C:x.png", "C:\\x.png", ".."])
def test_safe_join_refuses_escapes(tmp_path, name):
    with pytest.raises(FormatError) as e:
        safe_join(tmp_path, name, source=tmp_path / "labels.csv", line=7, field="image")
    assert isinstance(e.value, PosenetError)
    msg = str(e.value)
    assert "labels.csv" in msg and "line 7" in msg and "image" in msg


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="no symlinks")
def test_safe_join_refuses_symlink_out_of_root(tmp_path):
    root, outside = tmp_path / "root", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    (root / "link").symlink_to(outside, target_is_directory=True)
    with pytest.raises(FormatError, match="outside"):
        safe_join(root, "link/secret.txt")


def test_image_set_refuses_names_outside_its_folder(tmp_path):
    from posenet_hybrid.posebits.imageset import load_image_set

    (tmp_path / "labels.csv").write_text("image,arm_up\nimages/0.png,1\n../../etc/passwd,0\n")
    with pytest.raises(FormatError) as e:
        load_image_set(tmp_path)
    assert "labels.csv" in str(e.value) and "line 3" in str(e.value)
    (tmp_path / "labels.csv").write_text("image,arm_up\nimages/0.png,1\n")
    assert load_image_set(tmp_path).files == ["images/0.png"]
