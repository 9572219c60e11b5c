"""Atomic writes: the whole file or nothing, no temp files left behind."""

import pytest

from vk.files import atomic_write_text, cache_dir


def test_atomic_write_replaces_whole_files_and_leaves_no_temp(tmp_path):
    path = tmp_path / "a.json"
    atomic_write_text(path, "first")
    atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "a.json"
    atomic_write_text(path, "old")
    with pytest.raises(TypeError):
        atomic_write_text(path, None)  # not text: fails while writing the temp file
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_the_cache_is_vk_cache_else_the_home_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("VK_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c" / "casadi"
    monkeypatch.delenv("VK_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "vk" / "casadi"
    monkeypatch.setenv("VK_CACHE", "")  # empty: as if unset
    assert cache_dir() == tmp_path / "home" / ".cache" / "vk" / "casadi"
