"""``offboard identify FLIGHT.tlog``: fit hover thrust, rate-loop time constants, drag and
latency to a recorded flight (``offboard.identify``) and write them as a vehicle profile.

The profile's other values come from the flight's run.json (beside the tlog) when there is
one, else from --profile/--config (default the paper's). Exit 0 fitted, 2 usage error,
3 a log that cannot be fitted (one line says why), 1 an output that cannot be written.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from offboard.cli.args import (
    UsageError,
    add_profile_argument,
    config_from_args,
    positive_float,
    write_json_output,
)
from offboard.cli.progress import ProgressBar
from offboard.config import Config
from offboard.flight.provenance import RunRecord, RunRecordError, find_run_json
from offboard.identify import (
    CHANNEL_UNITS,
    CHANNELS,
    PARAMS,
    UNITS,
    Fit,
    FlightData,
    IdentifyError,
    compare_rows,
    flight_data,
    identify,
    profile_config,
    profile_toml,
)
from offboard.link import convert

EXIT_OK = 0
EXIT_IO = 1
EXIT_BAD_LOG = 3


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument("file", metavar="FLIGHT.tlog", help="the flight to fit")
    p.add_argument("--out", metavar="PROFILE.toml", help="write the identified profile here")
    p.add_argument(
        "--json", metavar="PATH|-", help="write the fit (values, std, RMS) as JSON (- for stdout)"
    )
    p.add_argument(
        "--plot",
        action="store_true",
        help="write FLIGHT.identify.png: measured vs simulated per channel (needs matplotlib)",
    )
    p.add_argument(
        "--window",
        type=positive_float,
        default=0.5,
        metavar="S",
        help="simulation window, s: each restarts from the measured state (default 0.5)",
    )
    p.add_argument("--system", type=int, metavar="ID", help="autopilot system id (default: first)")
    p.add_argument("--config", metavar="FILE.toml", help="base of the profile (no run.json)")
    add_profile_argument(p)
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def _base_config(args: argparse.Namespace, path: Path) -> tuple[Config, str]:
    if getattr(args, "profile", None) or getattr(args, "config", None):
        return config_from_args(args), "--profile/--config"
    run = find_run_json(path)
    if run is not None:
        try:
            rec = RunRecord.from_json(run, (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID))
            return rec.config, "run.json"
        except RunRecordError:
            pass
    return Config(), "defaults"


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.is_file():
        raise UsageError(f"no such file: {path}")
    if args.system is not None and not 1 <= args.system <= 255:
        raise UsageError(f"--system must be within 1..255, got {args.system}")
    base, origin = _base_config(args, path)
    try:
        data = flight_data(path, args.system)
        bar = ProgressBar("offboard identify", "evaluations", args.quiet)
        try:
            fit = identify(
                data,
                window_s=args.window,
                gravity_m_s2=base.vehicle.gravity_m_s2,
                progress=bar,
            )
        finally:
            bar.close()
    except IdentifyError as exc:
        sys.stderr.write(f"offboard identify: error: {exc}\n")
        return EXIT_BAD_LOG
    cfg = profile_config(base, fit)
    if not args.quiet:
        _print(fit, base, origin)
    try:
        if args.out:
            Path(args.out).write_text(profile_toml(cfg, fit, str(path)), encoding="utf-8")
            if not args.quiet:
                print(f"profile: {args.out}")
        if args.json:
            out = fit.to_json()
            out["base"] = origin
            out["compare"] = [
                {"name": n, "profile": _finite(a), "identified": b, "std": s}
                for n, a, b, s in compare_rows(fit, base)
            ]
            write_json_output(args, out)
    except OSError as exc:
        sys.stderr.write(f"offboard identify: error: cannot write: {exc.strerror or exc}\n")
        return EXIT_IO
    if args.plot:
        png = path.with_suffix(".identify.png")
        why = plot_fit(data, fit, png, args.window, base.vehicle.gravity_m_s2)
        if not args.quiet:
            print(why or f"plot: {png}")
    return EXIT_OK


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _print(fit: Fit, base: Config, origin: str) -> None:
    print(
        f"fitted {fit.samples} samples in {fit.windows} windows of {fit.extra['window_s']:g} s "
        f"(commands: {fit.source}; {fit.message})"
    )
    for k, u in zip(PARAMS, UNITS, strict=True):
        print(f"  {k:14s} {fit.values[k]:9.4f} +- {fit.std[k]:.4f} {u}")
    rms = ", ".join(
        f"{c} {fit.residual_rms[c]:.3f} {u}" for c, u in zip(CHANNELS, CHANNEL_UNITS, strict=True)
    )
    print(f"  residual RMS: {rms}")
    print(f"  against the profile ({origin}):")
    for name, a, b, s in compare_rows(fit, base):
        was = "-" if not math.isfinite(a) else f"{a:.4f}"
        print(f"    {name:30s} profile {was:>8s}  identified {b:.4f} +- {s:.4f}")


def plot_fit(d: FlightData, fit: Fit, png: Path, window_s: float, g: float) -> str | None:
    """Measured vs simulated rates and velocities; a reason string when it cannot plot."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "plot skipped: matplotlib is not installed (pip install -e '.[plot]')"
    import numpy as np

    from offboard.identify import _Model

    model = _Model(d, window_s, g)
    x = np.array([fit.values[k] for k in PARAMS])
    om, vel = model.simulate(x)
    sim = np.concatenate([om, vel], axis=2)
    meas = np.concatenate([model.rate_meas, model.vel_meas], axis=2)
    fig, axes = plt.subplots(6, 1, figsize=(10, 12), sharex=True)
    for i, ax in enumerate(axes):
        for w in range(model.t.shape[0]):
            ax.plot(model.t[w], meas[w, :, i], "k-", lw=0.8)
            ax.plot(model.t[w], sim[w, :, i], "r-", lw=0.8)
        ax.set_ylabel(f"{CHANNELS[i]} {CHANNEL_UNITS[i]}")
    axes[0].set_title("measured (black) vs simulated from each window start (red)")
    axes[-1].set_xlabel("vehicle time, s")
    fig.tight_layout()
    try:
        fig.savefig(png, dpi=90)
    except OSError as exc:
        return f"plot not written: {exc.strerror or exc}"
    finally:
        plt.close(fig)
    return None
