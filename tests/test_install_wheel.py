"""Installed like a library (issue 23, item 7): the wheel, installed into a fresh venv whose
folder is then mounted read-only (a wheel installed system-wide, a read-only container layer),
flies the lockstep demo, and the kernels' numba cache goes to the user's cache folder
($XDG_CACHE_HOME/offboard) instead of the package's ``__pycache__``.

The fresh venv gets its dependencies from the project's venv through a .pth file naming that
venv's site-packages: a path line, so the project's own editable install there (a finder
installed by a .pth of that folder) is not loaded, and ``import offboard`` is the wheel's.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# What a wheel is built from (a copy: setuptools' build/ in the checkout could hold stale files).
SOURCES = ("pyproject.toml", "README.md", "offboard", "sitl_stub")
# mount --bind the folder ($0) over itself, remount it read-only, run the command ("$@").
READ_ONLY = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'

SITE_PACKAGES = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
PROBE = """
import json
from pathlib import Path

import offboard
from offboard.model import kernel_support
from sitl_stub import fast_step

package = Path(offboard.__file__).parent
try:
    (package / "probe.txt").write_text("x")
    read_only = False
except OSError:
    read_only = True
import sitl_stub.physics_kernel  # the stub's kernel compiles on any CPU (15 s)

reason = kernel_support.unsupported_reason()
if reason is None:  # offboard's kernels run here: compile them now (into the cache), not in
    # the demo (where the lockstep stub would wait for them)
    import numpy as np

    from offboard.config import Config
    from offboard.controller import make_controller

    make_controller(Config(), np.zeros(3), 0)
print(json.dumps({
    "package": str(package),
    "read_only": read_only,
    "offboard_cache": kernel_support.offboard_cache_dir(None),
    "stub_cache": str(fast_step.cache_folder()),
    "reason": reason,
}))
"""


def _run(
    cmd: list[str], env: dict[str, str] | None = None, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=cwd)
    assert r.returncode == 0, (cmd, r.stdout[-2000:], r.stderr[-2000:])
    return r


def _read_only_prefix(folder: Path) -> list[str] | None:
    """A command prefix that runs its command with folder mounted read-only (in a mount
    namespace of its own: nothing changes outside), or None where mounts are impossible."""
    if shutil.which("unshare") is None:
        return None
    for unshare in (["unshare", "--mount"], ["unshare", "--map-root-user", "--mount"]):
        prefix = [*unshare, "sh", "-c", READ_ONLY, str(folder)]
        probe = subprocess.run([*prefix, "true"], capture_output=True, timeout=30)
        if probe.returncode == 0:
            return prefix
    return None


@pytest.mark.targets
def test_the_wheel_flies_from_a_read_only_install_and_caches_in_the_user_folder(
    tmp_path: Path,
) -> None:
    src = tmp_path / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    dist = tmp_path / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    _run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("offboard-*.whl")

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    _run([*pip, "--python", str(python), "install", "-q", "--no-deps", str(wheel)])
    site = Path(_run([str(python), "-c", SITE_PACKAGES]).stdout.strip())
    (site / "project-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    prefix = _read_only_prefix(venv)
    if prefix is None:  # no mount namespace here: the folder's write bits, for a non-root user
        if os.geteuid() == 0:
            pytest.skip("no mount namespace here, and root writes through a chmod a-w")
        subprocess.run(["chmod", "-R", "a-w", str(venv)], check=True)
        prefix = []
    cache = tmp_path / "xdg"
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env.update(
        XDG_CACHE_HOME=str(cache),
        HOME=str(tmp_path / "home"),
        PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}",
        VIRTUAL_ENV=str(venv),
        SITL_STUB_KERNEL="0",  # no detached compile of the stub's kernel outliving the test
    )
    run_dir = tmp_path / "run"  # the cwd: `python -m sitl_stub` must not find the checkout's
    run_dir.mkdir()
    try:
        probe = json.loads(
            _run([*prefix, str(python), "-c", PROBE], env=env, cwd=run_dir).stdout.splitlines()[-1]
        )
        assert Path(probe["package"]).is_relative_to(venv)  # the wheel's, not the checkout's
        assert probe["read_only"]
        for key in ("offboard_cache", "stub_cache"):
            folder = Path(probe[key])
            assert folder.parent == cache / "offboard", probe
            assert folder.name.startswith("numba-") and folder.is_dir()
        # what was compiled is in the user's folder
        assert any(Path(probe["stub_cache"]).rglob("physics_kernel.*.nbi"))
        if probe["reason"] is None:
            assert any(Path(probe["offboard_cache"]).rglob("kernel.*.nbi"))
        log = tmp_path / "log"
        demo = [str(venv / "bin" / "offboard"), "demo", "--quiet", "--duration", "2"]
        r = _run([*prefix, *demo, "--log", str(log)], env=env, cwd=run_dir)
        assert "Traceback" not in r.stderr and "error:" not in r.stderr, r.stderr
        run = json.loads((log / "run.json").read_text())
        assert run["platform"]["backend"] == ("numba" if probe["reason"] is None else "numpy")
        assert not list((venv / "lib").rglob("numba-*"))  # nothing cached in the install
    finally:
        if not prefix:
            subprocess.run(["chmod", "-R", "u+w", str(venv)], check=False)
