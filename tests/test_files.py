"""Atomic writes: the whole file or nothing, no temp files left behind."""

import pytest

from vk.files import atomic_path, atomic_write_text, cache_dir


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


def test_atomic_path_renames_on_success_only_and_sets_the_mode(tmp_path):
    path = tmp_path / "w.bin"
    with atomic_path(path, mode=0o640) as tmp:
        assert tmp.parent == tmp_path and tmp != path
        tmp.write_bytes(b"new")
        assert not path.exists()  # nothing visible before the block ends
    assert path.read_bytes() == b"new" and path.stat().st_mode & 0o777 == 0o640
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer failed")
    assert path.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["w.bin"]


def test_the_cache_is_vk_cache_else_the_home_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("VK_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c" / "casadi"
    monkeypatch.delenv("VK_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "vk" / "casadi"
    monkeypatch.setenv("VK_CACHE", "")  # empty: as if unset
    assert cache_dir() == tmp_path / "home" / ".cache" / "vk" / "casadi"
