"""Data spec parsing and dispatch: errors name the spec, ';' concatenates."""

from __future__ import annotations

import pytest

from echo_model.data import spec as spec_mod
from echo_model.data.spec import SpecError, load, parse


def test_parse_parts():
    p = parse("bvh:a.bvh,b.bvh?scale=0.056444&skip_first=1")
    assert (p.scheme, p.target, p.query) == ("bvh", "a.bvh,b.bvh", {"scale": "0.056444", "skip_first": "1"})
    assert parse("synthetic").target == "" and parse("synthetic").query == {}
    assert parse("sbu?split=test").query == {"split": "test"}


@pytest.mark.parametrize("bad,match", [
    ("", "empty"),
    ("nope:x", "unknown scheme 'nope'"),
    ("sbu?split", "bad query"),
    ("sbu?split=test&split=val", "twice"),
    ("sbu;;sbu", "empty entry"),
])
def test_parse_errors(bad, match):
    with pytest.raises(SpecError, match=match):
        load(bad)


def test_unknown_parameter_names_it(tmp_path):
    with pytest.raises(SpecError, match=r"unknown parameter\(s\) \['pears'\]"):
        load(f"sbu:{tmp_path}?pears=s01s02")


def test_bad_value_names_key():
    p = spec_mod.Params("x?n=abc", {"n": "abc", "f": "-1", "b": "maybe"})
    with pytest.raises(SpecError, match="n='abc' is not an integer"):
        p.get_int("n", 1)
    with pytest.raises(SpecError, match="f=-1.0 must be > 0"):
        p.get_float("f", 1.0, positive=True)
    with pytest.raises(SpecError, match="b='maybe'"):
        p.get_bool("b", False)


def test_mcap_dispatch_missing_module(monkeypatch):
    import importlib

    real = importlib.import_module

    def fake(name, *a, **k):
        if name == "echo_model.data.recording":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real(name, *a, **k)

    monkeypatch.setattr(spec_mod.importlib, "import_module", fake)
    with pytest.raises(SpecError, match="source 'mcap' is not available"):
        load("mcap:x.mcap")


def test_dispatch_wraps_loader_errors(monkeypatch, tmp_path):
    mod = type("M", (), {})()

    def boom(target, params):
        raise OSError(f"cannot open {target}")

    mod.load = boom
    monkeypatch.setattr(spec_mod.importlib, "import_module", lambda name: mod)
    with pytest.raises(SpecError, match=r"'mcap:/x/y.mcap'.*cannot open /x/y.mcap"):
        load("mcap:/x/y.mcap")


def _write_sbu_clip(root, pair, cls):
    d = root / pair / cls / "001"
    d.mkdir(parents=True)
    line = ",".join(["1"] + ["0.5,0.5,2.0"] * 30)
    (d / "skeleton_pos.txt").write_text(line + "\n" + line.replace("1,", "2,", 1) + "\n")


def test_semicolon_concatenates(tmp_path):
    _write_sbu_clip(tmp_path / "a", "s01s02", "01")
    _write_sbu_clip(tmp_path / "b", "s03s04", "06")
    seqs = load(f"sbu:{tmp_path / 'a'} ; sbu:{tmp_path / 'b'}")
    assert [s.label for s in seqs] == ["approaching", "hugging"]


def test_file_errors_name_spec_and_file(tmp_path):
    d = tmp_path / "s01s02" / "05" / "001"
    d.mkdir(parents=True)
    (d / "skeleton_pos.txt").write_text("1,2,3\n")
    with pytest.raises(SpecError) as info:
        load(f"sbu:{tmp_path}?split=train")
    msg = str(info.value)
    assert f"sbu:{tmp_path}?split=train" in msg and "skeleton_pos.txt" in msg and "line 1" in msg
    assert info.value.spec == f"sbu:{tmp_path}?split=train"
