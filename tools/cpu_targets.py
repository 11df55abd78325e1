"""The controller's speed and numbers under several CPU targets on this one machine (issue 23).

For each target (the host's best; ``haswell``: AVX2 and FMA, no AVX-512; ``generic``: numba's
x86-64 baseline, whose fma is a call to glibc's; ``generic-nofma``: that with glibc's software
fma, as on a CPU without FMA; only when asked for), one after another in one run, each in a
fresh process with its own numba cache folder (the first call compiles: not timed):

- ``offboard bench --json`` (improved, paper, pid; M = 20, 1000, 4000 by default): p50, p99
  and thread-CPU p50 of one controller step, and the numpy reference beside it;
- the wall time of the lockstep ``offboard demo --quiet`` (20 s of flight), best of --demos;
- the kernels' output hashes (tests/kernel_hashes.py) against the committed ones.

The targets other than the host also disable numpy's AVX2/AVX-512 loops
(``NPY_DISABLE_CPU_FEATURES``) and pick another OpenBLAS kernel (``OPENBLAS_CORETYPE``), as a
machine without them would run. Prints a markdown table per figure; ``--json`` writes them all.

    python tools/cpu_targets.py [--targets host,haswell,generic] [--particles 20,1000,4000]
                                [--quick] [--demos 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
NO_AVX = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"  # numpy's dispatch targets above x86-64-v2
TARGETS: dict[str, dict[str, str]] = {
    "host": {},
    "haswell": {
        "NUMBA_CPU_NAME": "haswell",
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Haswell",
    },
    "generic": {
        "NUMBA_CPU_NAME": "generic",
        "NPY_DISABLE_CPU_FEATURES": NO_AVX,
        "OPENBLAS_CORETYPE": "Nehalem",
    },
    # A CPU without FMA at all: glibc's fma (which the generic target calls) in software.
    "generic-nofma": {
        "NUMBA_CPU_NAME": "generic",
        "NPY_DISABLE_CPU_FEATURES": NO_AVX,
        "OPENBLAS_CORETYPE": "Nehalem",
        "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F",
    },
}
CONTROLLERS = ("improved", "paper", "pid")


def _run(argv: list[str], env: dict[str, str], timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout_s, check=False)  # fmt: skip


def _offboard(*args: str) -> list[str]:
    return [sys.executable, "-m", "offboard", *args]


def measure(name: str, particles: str, quick: bool, demos: int) -> dict[str, Any]:
    """The figures of one target (a fresh cache folder: the first run compiles)."""
    env = {**os.environ, **TARGETS[name]}
    env["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix=f"offboard-{name}-")
    env.pop("OFFBOARD_DEBUG", None)
    out: dict[str, Any] = {"env": TARGETS[name]}
    with tempfile.TemporaryDirectory() as tmp:
        warm = _run(_offboard("demo", "--quiet", "--duration", "1", "--log", f"{tmp}/w"), env, 900)
        if warm.returncode != 0:
            out["error"] = warm.stderr.strip().splitlines()[-1:] or ["demo failed"]
            return out
        walls = []
        for k in range(demos):
            t0 = time.perf_counter()
            r = _run(_offboard("demo", "--quiet", "--log", f"{tmp}/d{k}"), env, 900)
            walls.append(time.perf_counter() - t0)
            if r.returncode != 0:
                out["demo_error"] = r.stderr.strip()
        out["demo_wall_s"] = walls
        bench: dict[str, Any] = {}
        for controller in CONTROLLERS:
            js = Path(tmp) / f"{controller}.json"
            argv = [
                "bench",
                "--particles",
                particles,
                "--controller",
                controller,
                "--json",
                str(js),
            ]
            r = _run(_offboard(*argv, *(["--quick"] if quick else [])), env, 1800)
            if r.returncode != 0:
                bench[controller] = {"error": r.stderr.strip()}
                continue
            doc = json.loads(js.read_text())
            bench[controller] = doc["by_controller"][controller]
            out["fingerprint"] = doc["machine"]["fingerprint"]
        out["bench"] = bench
    code = "import json, kernel_hashes as k; print(json.dumps(k.compute()))"
    r = _run([sys.executable, "-c", code], {**env, "PYTHONPATH": str(ROOT / "tests")}, 900)
    if r.returncode == 0:
        stored = json.loads((ROOT / "tests" / "fixtures" / "kernel_hashes.json").read_text())
        got = json.loads(r.stdout.strip().splitlines()[-1])
        out["hashes_equal"] = sorted(k for k in got if got[k] == stored.get(k))
        out["hashes_differ"] = sorted(k for k in got if got[k] != stored.get(k))
    return out


def table(results: dict[str, dict[str, Any]], particles: list[str]) -> str:
    """The markdown tables: step p50 / p99 / CPU per controller and M, numpy beside, demo."""
    head = "| target | numba_cpu | controller | M | p50 ms | p99 ms | cpu p50 ms | numpy p50 ms |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        cpu = (res.get("fingerprint") or {}).get("numba_cpu", "?")
        for controller, rows in (res.get("bench") or {}).items():
            for m in particles:
                f = rows.get(m)
                if not f:
                    continue
                numpy = f.get("numpy_p50")
                lines.append(
                    f"| {name} | {cpu} | {controller} | {m} | {f['p50']:.2f} | {f['p99']:.2f} | "
                    f"{f['cpu_p50']:.2f} | {'-' if numpy is None else f'{numpy:.2f}'} |"
                )
    lines += [
        "",
        "| target | lockstep demo wall s (20 s of flight) | kernel hashes |",
        "|---|---|---|",
    ]
    for name, res in results.items():
        walls = ", ".join(f"{w:.2f}" for w in res.get("demo_wall_s", [])) or res.get("error", "?")
        differ = res.get("hashes_differ")
        hashes = "?" if differ is None else ("all equal" if not differ else f"differ: {differ}")
        lines.append(f"| {name} | {walls} | {hashes} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", default="host,haswell,generic")
    ap.add_argument("--particles", default="20,1000,4000")
    ap.add_argument("--quick", action="store_true", help="offboard bench --quick")
    ap.add_argument("--demos", type=int, default=3, help="timed demo runs per target")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    names = [t.strip() for t in a.targets.split(",") if t.strip()]
    unknown = [t for t in names if t not in TARGETS]
    if unknown:
        ap.error(f"unknown target {unknown[0]!r} (known: {', '.join(TARGETS)})")
    if a.demos < 1:
        ap.error("--demos must be at least 1")
    results = {}
    for name in names:
        print(f"[{time.strftime('%H:%M:%S')}] {name} ...", file=sys.stderr, flush=True)
        results[name] = measure(name, a.particles, a.quick, a.demos)
    print(table(results, a.particles.split(",")))
    if a.json is not None:
        a.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
