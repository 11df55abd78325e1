"""Where the kernels' numba cache goes (issue 23, item 7): the package's ``__pycache__`` when it
can be written, else the user's cache folder (or NUMBA_CACHE_DIR when set), else a private
temporary folder; never an exception. A new keyed folder removes the stale ``numba-<16 hex>``
folders beside it, and nothing else. Folders made unwritable here by a file in their place:
the tests run as root, which permissions do not stop.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from offboard.model.kernel_support import CACHE_SOURCE_MARK, keyed_cache_dir

STALE = "numba-0123456789abcdef"


@pytest.fixture
def pkg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A package with one kernel module; the user's cache in tmp_path/xdg, tmp in tmp_path/t."""
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "a_kernel.py").write_text("x = 1\n")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    (tmp_path / "t").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "t"))
    return package


def _block(path: Path) -> None:
    """A file where the folder would go: neither it nor anything under it can be made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("not a folder\n")


def _no_home() -> Path:
    raise RuntimeError("Could not determine home directory.")  # what pathlib says then


def test_a_writable_package_caches_in_its_pycache(pkg: Path) -> None:
    got = Path(keyed_cache_dir(None, pkg))
    assert got.parent == pkg / "__pycache__" and got.is_dir()
    assert (got / CACHE_SOURCE_MARK).read_text().strip() == str(pkg)


def test_a_read_only_package_caches_in_the_user_cache_folder(
    pkg: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _block(pkg / "__pycache__")
    got = Path(keyed_cache_dir(None, pkg))
    assert got.parent == tmp_path / "xdg" / "offboard" and got.is_dir()
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # not absolute: ignored (XDG spec)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    got = Path(keyed_cache_dir(None, pkg))
    assert got.parent == tmp_path / "home" / ".cache" / "offboard"


def test_numba_cache_dir_comes_first_and_is_passed_by_when_unwritable(
    pkg: Path, tmp_path: Path
) -> None:
    mine = tmp_path / "mine"
    assert Path(keyed_cache_dir(str(mine), pkg)).parent == mine
    _block(tmp_path / "blocked")
    got = Path(keyed_cache_dir(str(tmp_path / "blocked"), pkg))
    assert got.parent == pkg / "__pycache__"


def test_then_a_private_temporary_folder_then_no_exception(
    pkg: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _block(pkg / "__pycache__")
    _block(tmp_path / "xdg" / "offboard")
    got = Path(keyed_cache_dir(None, pkg))
    private = tmp_path / "t" / f"offboard-{os.getuid()}"
    assert got.parent == private and private.stat().st_mode & 0o777 == 0o700
    # someone else's (or anyone's) folder there is not used: numba's cache files are code
    private.chmod(0o755)
    assert Path(keyed_cache_dir(None, pkg)).parent == pkg / "__pycache__"  # nothing writable
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.delenv("HOME")
    monkeypatch.setattr(Path, "home", _no_home)
    assert Path(keyed_cache_dir(None, pkg)).parent == pkg / "__pycache__"


def test_a_new_folder_removes_only_stale_keyed_siblings_in_the_package(
    pkg: Path, tmp_path: Path
) -> None:
    cache = pkg / "__pycache__"
    first = Path(keyed_cache_dir(None, pkg))
    (first / "model_abc").mkdir()  # what numba writes there
    outside = tmp_path / "outside"
    outside.mkdir()
    keep = [
        cache / "numba-0123",  # not 16 hex digits
        cache / "numba-0123456789ABCDEF",  # not lower-case hex
        cache / "numba-0123456789abcdef0",  # 17
        cache / "other",
        cache / "kernel.cpython-311.pyc",
    ]
    for path in keep[:4]:
        path.mkdir()
    keep[4].write_text("")
    (cache / "numba-fedcba9876543210").symlink_to(outside)  # a link: not followed, kept
    (outside / "precious").write_text("1")
    (pkg / "a_kernel.py").write_text("x = 2\n")  # a new source: a new folder
    second = Path(keyed_cache_dir(None, pkg))
    assert second != first and second.is_dir()
    assert not first.exists()  # the earlier source's, with what numba wrote in it
    assert all(path.exists() for path in keep)
    assert (cache / "numba-fedcba9876543210").is_symlink() and (outside / "precious").exists()
    (cache / STALE).mkdir()
    assert Path(keyed_cache_dir(None, pkg)) == second  # not new: nothing removed
    assert (cache / STALE).is_dir()


def test_in_a_shared_folder_only_this_packages_earlier_folders_go(
    pkg: Path, tmp_path: Path
) -> None:
    shared = tmp_path / "shared"  # NUMBA_CACHE_DIR, or the user's cache folder
    other_pkg = tmp_path / "other_checkout"
    other_pkg.mkdir()
    marks = {
        "numba-000000000000000a": str(pkg),  # this package's earlier source: stale
        "numba-000000000000000b": str(other_pkg),  # another checkout's, which exists: kept
        "numba-000000000000000c": str(tmp_path / "gone"),  # an uninstalled one's: stale
        "numba-000000000000000d": None,  # no mark (an older offboard's): kept
    }
    for name, source in marks.items():
        (shared / name).mkdir(parents=True)
        if source is not None:
            (shared / name / CACHE_SOURCE_MARK).write_text(source + "\n")
    got = Path(keyed_cache_dir(str(shared), pkg))
    assert got.parent == shared
    left = {p.name for p in shared.iterdir()} - {got.name}
    assert left == {"numba-000000000000000b", "numba-000000000000000d"}
