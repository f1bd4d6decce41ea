"""The guard on numba's cache: a changed source beside a kernel drops the folder's index."""

from __future__ import annotations

from pathlib import Path

from us_core import kernel_cache


def _folder(tmp_path: Path) -> tuple[Path, Path]:
    src = tmp_path / "pkg"
    (src / "__pycache__").mkdir(parents=True)
    (src / "_kernels.py").write_text("X = 1\n")
    (src / "other.py").write_text("Y = 2\n")
    return src, src / "__pycache__"


def test_an_unchanged_folder_keeps_its_index(tmp_path: Path) -> None:
    src, cache = _folder(tmp_path)
    index = cache / "_kernels.f-1.py311.nbi"
    index.write_bytes(b"index")
    assert kernel_cache._fresh(src) is True  # no stamp yet: the old index goes
    assert not index.exists() and (cache / kernel_cache.STAMP).is_file()
    index.write_bytes(b"index")  # numba writes a new one
    kernel_cache._fresh.cache_clear()
    assert kernel_cache._fresh(src) is False
    assert index.exists()


def test_a_changed_source_beside_the_kernel_drops_the_index(tmp_path: Path) -> None:
    src, cache = _folder(tmp_path)
    kernel_cache._fresh(src)
    index, data = cache / "_kernels.f-1.py311.nbi", cache / "_kernels.f-1.py311.1.nbc"
    index.write_bytes(b"index")
    data.write_bytes(b"data")
    (src / "other.py").write_text("Y = 3\n")  # not the kernel's own file: numba would not see it
    kernel_cache._fresh.cache_clear()
    assert kernel_cache._fresh(src) is True
    assert not index.exists()
    assert data.exists()  # only the index goes; a process reading it compiles
    kernel_cache._fresh.cache_clear()
    assert kernel_cache._fresh(src) is False


def test_a_folder_it_cannot_write_is_left_alone(tmp_path: Path) -> None:
    src, cache = _folder(tmp_path)
    cache.rmdir()
    cache.write_text("not a folder")  # mkdir and the stamp fail
    kernel_cache._fresh.cache_clear()
    assert kernel_cache._fresh(src) is False


def test_the_kernel_folders_are_stamped() -> None:
    import formulations._banded_numba as fb
    import us_core._numba as un

    for module in (un, fb):
        stamp = Path(module.__file__).parent / "__pycache__" / kernel_cache.STAMP
        assert stamp.read_text().strip() == kernel_cache._digest(Path(module.__file__).parent)
