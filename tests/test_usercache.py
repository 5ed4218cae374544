"""The user cache: where it is, its bound with least-recently-used eviction, and `ssmr-cosim cache`."""
from __future__ import annotations

import os
import time

import pytest

from orchestration import usercache
from orchestration.cli import main


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv(usercache.HOME_ENV, str(tmp_path / "cache"))
    monkeypatch.delenv(usercache.MAX_ENV, raising=False)
    return tmp_path / "cache"


def _entry(kind: str, name: str, size: int, age: float) -> None:
    path = usercache.folder(kind) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    stamp = time.time() - age
    os.utime(path, (stamp, stamp))


def test_home_follows_the_variable_then_xdg_then_the_home_folder(tmp_path, monkeypatch):
    monkeypatch.setenv(usercache.HOME_ENV, str(tmp_path / "mine"))
    assert usercache.home() == tmp_path / "mine"
    monkeypatch.delenv(usercache.HOME_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert usercache.home() == tmp_path / "xdg" / "ssmr-cosim"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/is/ignored")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert usercache.home() == tmp_path / "h" / ".cache" / "ssmr-cosim"


def test_an_unknown_kind_is_refused_naming_the_kinds():
    with pytest.raises(ValueError, match="expected one of check, compiled, fmus"):
        usercache.folder("results")


@pytest.mark.parametrize("text, size", [("0", 0), ("1500", 1500), ("500M", 500 * 10 ** 6), ("2G", 2 * 10 ** 9),
                                        ("1.5k", 1500), ("3MB", 3 * 10 ** 6)])
def test_sizes_parse(text, size):
    assert usercache.parse_size(text) == size


@pytest.mark.parametrize("text", ["", "big", "-1", "nan", "1T", "inf"])
def test_bad_sizes_are_refused(text):
    with pytest.raises(ValueError, match="cache size"):
        usercache.parse_size(text)


def test_eviction_removes_the_least_recently_used_until_within_the_bound(home):
    _entry("check", "old", 400, age=300)
    _entry("compiled", "middle", 400, age=200)
    _entry("check", "new", 400, age=100)
    assert usercache.usage() == {"check": (2, 800), "compiled": (1, 400), "fmus": (0, 0)}
    removed = usercache.evict(limit=900)
    assert [p.name for p in removed] == ["old"]
    usercache.touch(usercache.folder("compiled") / "middle")   # reused now: kept over "new"
    removed = usercache.evict(limit=500)
    assert [p.name for p in removed] == ["new"]
    assert [e.path.name for e in usercache.entries()] == ["middle"]


def test_the_entry_just_written_goes_last(home):
    _entry("check", "a", 600, age=10)
    _entry("check", "b", 600, age=300)
    removed = usercache.evict(limit=700, keep=usercache.folder("check") / "b")
    assert [p.name for p in removed] == ["a"]


def test_a_folder_entry_counts_its_files_and_goes_whole(home, monkeypatch):
    big = usercache.folder("compiled") / "key"
    (big / "modelmath").mkdir(parents=True)
    (big / "modelmath" / "blocks.so").write_bytes(b"y" * 1000)
    (big / "complete.txt").write_text("ok")
    assert usercache.usage()["compiled"] == (1, 1002)
    monkeypatch.setenv(usercache.MAX_ENV, "100")
    assert usercache.evict() == [big] and not big.exists()


def test_the_cache_command_shows_and_clears(home, capsys):
    _entry("check", "verdicts.json", 2_000_000, age=5)
    assert main(["cache"]) == 0
    out = capsys.readouterr().out
    assert str(home) in out and "check" in out and "2.0 MB" in out
    assert main(["cache", "--clear", "compiled"]) == 0
    assert "removed 0 entries" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert "removed 1 entries (2.0 MB)" in capsys.readouterr().out
    assert usercache.entries() == []


def test_the_cache_command_names_a_bad_bound(home, monkeypatch, capsys):
    monkeypatch.setenv(usercache.MAX_ENV, "lots")
    assert main(["cache"]) == 2
    err = capsys.readouterr().err
    assert "SSMR_COSIM_CACHE_MAX" in err and "'lots'" in err and "Traceback" not in err
