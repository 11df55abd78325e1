"""Whether the vehicle runs the compiled physics step, and its constants and I/O vector.

``sitl_stub.physics_kernel`` defines the stub's numbers: the same bits on every CPU numba
compiles for (IEEE operations in one written order, no libm, no BLAS). The readable reference
(``physics``, ``flight``) agrees with it within rounding (tests/test_stub_physics_kernel.py) and
flies only where numba is not installed, or when asked for: ``SITL_STUB_KERNEL=0`` in the
environment, or ``sitl-stub --no-kernel``.

The kernel is loaded from numba's cache when the vehicle is built (about 0.4 s, before the
first HEARTBEAT). Compiling it takes 10-20 s, once per version of its source: a stub that
finds no compiled kernel in the cache does not wait for that (a controller's connect timeout
would run out) but flies the reference and has a detached process compile the cache for the
next start (``compile_in_background``).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from offboard.model.kernel_support import FMA_SOURCES, keyed_cache_dir
from offboard.model.params import VehicleParams
from sitl_stub.flight import RatePID

ENV_SWITCH = "SITL_STUB_KERNEL"
# The kernel's I/O slots the vehicle sets per step (sitl_stub.physics_kernel, without numba).
IO_MODE, IO_THRUST, IO_GROUND, IO_YAW = 0, 1, 21, 29
MODE_OFF, MODE_RATES, MODE_ATTITUDE = 0.0, 1.0, 2.0
PACKAGE = Path(__file__).resolve().parent
COMPILE_LOCK_S = 300.0  # a background compile younger than this is still running


def cache_folder() -> Path:
    """numba's cache folder of the stub's kernel: keyed on sitl_stub/**/*kernel*.py, under
    $NUMBA_CACHE_DIR or sitl_stub/__pycache__ (apart from offboard's, keyed on its own), and on
    offboard's fma_kernel.py, which it inlines."""
    user_dir = os.environ.get("NUMBA_CACHE_DIR") or None
    return Path(keyed_cache_dir(user_dir, PACKAGE, extra=FMA_SOURCES))


def cache_warm() -> bool:
    """Does numba's cache hold a compiled physics_steps for these sources?"""
    return any(cache_folder().glob("*/physics_kernel.physics_steps-*.nbi"))


def compile_in_background() -> bool:
    """Start a detached process that compiles the kernel into the cache (unless one started
    less than COMPILE_LOCK_S ago). -> whether one was started."""
    folder = cache_folder()
    lock = folder / "compiling.lock"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if lock.exists() and time.time() - lock.stat().st_mtime < COMPILE_LOCK_S:
            return False
        lock.write_text(f"{os.getpid()}\n", encoding="utf-8")
        code = (
            "import pathlib\n"
            "try:\n"
            "    import sitl_stub.physics_kernel\n"
            "finally:\n"
            f"    pathlib.Path({str(lock)!r}).unlink(missing_ok=True)\n"
        )
        subprocess.Popen(
            [sys.executable, "-c", code],
            cwd=PACKAGE.parent,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError:
        return False
    return True


def platform_reason() -> str | None:
    """None when the compiled step may run (numba is installed and not switched off), else why
    not. No check of the CPU or BLAS: the kernel's numbers are the same on all. No side effect:
    the cache is not looked at."""
    if os.environ.get(ENV_SWITCH, "1").strip() in ("0", "no", "off", "false"):
        return f"{ENV_SWITCH}=0 asks for the reference"
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    return None


@cache
def unsupported_reason() -> str | None:
    """None when the compiled step runs here, else why not; a cold cache starts the
    background compile."""
    reason = platform_reason()
    if reason is not None:
        return reason
    if load.cache_info().currsize == 0 and not cache_warm():
        started = compile_in_background()
        return "the kernel is not compiled yet" + (
            " (compiling it in the background for the next start)" if started else ""
        )
    try:
        load()
    except Exception as exc:  # an unsupported numba or LLVM: the reference runs
        return f"the kernel does not compile here ({type(exc).__name__}: {exc})"
    return None


_loader: threading.Thread | None = None
_loader_lock = threading.Lock()


def _compile_then_decide() -> None:
    """unsupported_reason(), compiling the kernel here first when the cache is cold."""
    if platform_reason() is None and not cache_warm():
        try:
            load()
        except Exception:  # unsupported_reason says why (it calls load() again)
            pass
    unsupported_reason()


def prepare() -> None:
    """Decide (and load the kernel, compiling it on a cold cache) on a thread of its own,
    while the caller goes on: the stub's lockstep server sends its first HEARTBEAT and waits
    for a peer meanwhile; ``ready`` joins. A lockstep flight so always runs the compiled step
    where numba is installed, and flies the same bits on a cold cache as on a warm one."""
    global _loader
    with _loader_lock:
        if _loader is None:
            _loader = threading.Thread(target=_compile_then_decide, name="stub-kernel", daemon=True)
            _loader.start()


def ready() -> str | None:
    """unsupported_reason(), after the thread of ``prepare`` (if any) has finished."""
    with _loader_lock:
        loader = _loader
    if loader is not None:
        loader.join()
    return unsupported_reason()


@cache
def load() -> ModuleType:
    """The kernel module (compiled, or loaded from numba's cache, on first use)."""
    from sitl_stub import physics_kernel

    return physics_kernel


def constants(p: VehicleParams, pid: RatePID, dt_s: float, att_gain: np.ndarray) -> np.ndarray:
    """The kernel's constant vector k (N_K,) for a vehicle: IEEE operations on the parameters
    (no libm, no LAPACK), so the same bits on every machine."""
    kn = load()
    k = np.zeros(kn.N_K)
    k[kn.K_AINV : kn.K_AINV + 16] = p.allocation_inv.ravel()  # Gauss-Jordan, params.inverse
    k[kn.K_A : kn.K_A + 16] = np.asarray(p.allocation, dtype=float).ravel()
    k[kn.K_INV_M] = 1.0 / p.mass_kg
    k[kn.K_G] = p.gravity_m_s2
    k[kn.K_KX : kn.K_KX + 3] = [v / p.mass_kg for v in p.drag_n_s_m]
    k[kn.K_KE : kn.K_KE + 3] = [float(v) for v in p.rot_drag_n_m_s]
    k[kn.K_J : kn.K_J + 3] = [float(v) for v in p.inertia_kg_m2]
    k[kn.K_INV_TAU_M] = 1.0 / p.motor_time_constant_s
    s_max = p.max_rotor_speed_rad_s
    s2_max = s_max * s_max  # not ** 2: Python's float power is libm's pow
    k[kn.K_S_MAX] = s_max
    k[kn.K_S2_MAX] = s2_max
    k[kn.K_THRUST_HI] = 4.0 * p.thrust_coeff_n_s2 * s2_max
    k[kn.K_MAX_THRUST] = 4.0 * (p.thrust_coeff_n_s2 * s2_max)  # p.max_thrust_n
    k[kn.K_KP : kn.K_KP + 3] = pid.kp
    k[kn.K_KI : kn.K_KI + 3] = pid.ki
    k[kn.K_I_LIMIT] = pid.i_limit
    k[kn.K_PID_KE : kn.K_PID_KE + 3] = pid.ke
    k[kn.K_PID_J : kn.K_PID_J + 3] = pid.j
    k[kn.K_DT] = dt_s
    k[kn.K_MAX_RATE : kn.K_MAX_RATE + 3] = np.asarray(p.max_rate_rad_s, dtype=float)
    k[kn.K_ATT_GAIN : kn.K_ATT_GAIN + 3] = att_gain
    return k


class CompiledStep:
    """The compiled step of one vehicle: its constants, I/O vector and views into it."""

    def __init__(self, p: VehicleParams, pid: RatePID, dt_s: float, att_gain: np.ndarray):
        kn = load()
        assert (kn.IO_MODE, kn.IO_THRUST, kn.IO_GROUND, kn.IO_YAW) == (
            IO_MODE,
            IO_THRUST,
            IO_GROUND,
            IO_YAW,
        )
        assert (kn.MODE_OFF, kn.MODE_RATES, kn.MODE_ATTITUDE) == (
            MODE_OFF,
            MODE_RATES,
            MODE_ATTITUDE,
        )
        self.kernel: Any = kn.physics_steps
        self.k = constants(p, pid, dt_s, att_gain)
        self.io = np.zeros(kn.N_IO)
        io = self.io
        self.rates_in = io[kn.IO_RATES : kn.IO_RATES + 3]
        self.q_in = io[kn.IO_Q : kn.IO_Q + 4]
        self.wind = io[kn.IO_WIND : kn.IO_WIND + 3]
        self.accel = io[kn.IO_ACCEL : kn.IO_ACCEL + 3]
        self.ang = io[kn.IO_ANG : kn.IO_ANG + 3]
        self.rates_sp = io[kn.IO_RATES_SP : kn.IO_RATES_SP + 3]
        self.rotor_cmd = io[kn.IO_ROTOR_CMD : kn.IO_ROTOR_CMD + 4]
