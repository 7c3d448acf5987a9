"""Teaching on this machine, the whole loop: teach -> ingest -> fit -> serve -> SIL trials.

    python benchmarks/teach_loop.py OUT_DIR [--trials 40] [--transport zenoh] [--fast] [--no-inprocess]

1. the scripted hand (``pipeline.sil.teach.teach_plant``, a spawned process) drags the LWR 4+
   along the six human-like teaching reaches (``teaching_paths``) and publishes ``joint_states`` at
   1 kHz with ``start``/``stop`` on ``teach/control``; ``record_demos`` here records them into the
   ROS 2 bag ``OUT/taught`` (mcap storage);
2. ``pipeline ingest OUT/taught -o OUT/demos.npz``; 3. ``pipeline fit`` (default config);
4. a SIL lockstep campaign (``--task reach``, dynamic) with the taught model: the node in a spawned
   process serving the model over the transport, the plant here; and the same trials in process.

Writes ``OUT/teach_loop.json`` (every figure) and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path


def _campaign_figures(m: dict, t_start: float) -> dict:
    """The figures of one reach campaign's metrics ``m`` begun at ``t_start`` (perf_counter)."""
    return {
        "successes": m["successes"],
        "trials": m["trials"],
        "reached": m.get("reached"),
        "min_clearance": m["min_clearance"],
        "wall_s": time.perf_counter() - t_start,
        "failed": m.get("failed_trials"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transport", default="zenoh")
    ap.add_argument("--fast", action="store_true", help="teach as fast as possible (not on the wall clock)")
    ap.add_argument("--no-inprocess", action="store_true")
    ap.add_argument("--no-sil", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="only redraw OUT/teach_loop.png from OUT")
    a = ap.parse_args()
    out: Path = a.out
    if a.plot_only:
        plot(out)
        return
    out.mkdir(parents=True, exist_ok=True)
    fig: dict = {}

    from pipeline.sil.teach import teach_sil
    from pipeline.sim.commands import load_inputs

    t0 = time.perf_counter()
    ctx0 = load_inputs()
    bag = out / "taught"
    summ = teach_sil(ctx0, bag, transport=a.transport, realtime=not a.fast, overwrite=True)
    fig["teach"] = {
        "wall_s": time.perf_counter() - t0,
        "demos": len(summ["demos"]),
        "samples": summ["samples"],
        "counts": summ["counts"],
        "plant": summ["plant"],
        "spans": summ["demos"],
    }
    print(
        f"teach: {len(summ['demos'])} demos, {summ['samples']} poses, {fig['teach']['wall_s']:.1f} s",
        flush=True,
    )

    def cli(*args: str) -> str:
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"pipeline {' '.join(args)} failed: {r.stderr}")
        print(r.stdout, end="", flush=True)
        return r.stdout

    t1 = time.perf_counter()
    fig["ingest"] = cli("ingest", str(bag), "-o", str(out / "demos.npz"))
    fig["ingest_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    fig["fit"] = cli("fit", str(out / "demos.npz"), "-o", str(out / "model.json"))
    fig["fit_s"] = time.perf_counter() - t1
    model = json.loads((out / "model.json").read_text())
    fig["certificate"] = model["certificate"]
    fig["K"] = model["n_components"]
    fig["demo_starts"] = model.get("demo_starts")
    print(f"certificate: {model['certificate']}", flush=True)

    from pipeline.avoidance.modes import AvoidanceMode
    from pipeline.sil.campaign import SilRunner
    from pipeline.sim.campaign import run_campaign, sample_trials
    from pipeline.sim.commands import _reach_starts

    ctx = load_inputs(model=out / "model.json", task="reach")
    warn: list[str] = []
    starts = _reach_starts(ctx, warn)
    fig["reach_warnings"] = warn
    specs = sample_trials(
        ctx.config, a.trials, a.seed, AvoidanceMode.DYNAMIC, task="reach", model=ctx.model, starts=starts
    )
    if not a.no_inprocess:
        t1 = time.perf_counter()
        m = run_campaign(out / "run_inprocess", specs, ctx, workers=1, run_info={"task": "reach"})
        fig["inprocess"] = _campaign_figures(m, t1)
        print(f"in process: {m['successes']}/{m['trials']} ({fig['inprocess']['wall_s']:.0f} s)", flush=True)
    if not a.no_sil:
        t1 = time.perf_counter()
        runner = SilRunner(ctx, AvoidanceMode.DYNAMIC, transport=a.transport, lockstep=True)
        m = run_campaign(out / "run_sil", specs, ctx, run_info={"task": "reach"}, runner=runner)
        fig["sil"] = _campaign_figures(m, t1)
        print(
            f"SIL lockstep ({a.transport}): {m['successes']}/{m['trials']} ({fig['sil']['wall_s']:.0f} s)",
            flush=True,
        )
        if not a.no_inprocess:
            same = 0
            for s in specs:
                j1 = json.loads((out / "run_sil" / "trials" / f"{s.index:03d}.json").read_text())
                j2 = json.loads((out / "run_inprocess" / "trials" / f"{s.index:03d}.json").read_text())
                same += j1["success"] == j2["success"] and j1["end"] == j2["end"]
            fig["same_outcomes"] = same
            print(f"same outcome in SIL and in process: {same}/{len(specs)}", flush=True)
    (out / "teach_loop.json").write_text(json.dumps(fig, indent=1, default=str))
    plot(out)


def plot(out: Path) -> None:
    """``OUT/teach_loop.png``: the taught flange demos (from the bag, through ingest's reader), the
    fitted model's rollouts from their starts, and the SIL trials' executed flange paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pipeline.ingest.demos import load_demos
    from pipeline.seds.model import SedsModel

    demos = load_demos(out / "demos.npz")
    model = SedsModel.load(out / "model.json")
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    runs = sorted((out / "run_sil" / "trials").glob("*.npz"))
    for ax, (i, j, lab) in zip(axes, [(0, 1, "y [m]"), (0, 2, "z [m]")], strict=True):
        for k, (_, x, _) in enumerate(demos.split()):
            ax.plot(
                x[:, i],
                x[:, j],
                color="tab:blue",
                lw=2.0,
                label="taught demos (bag -> ingest)" if k == 0 else None,
            )
        for k, r in enumerate(runs):
            with np.load(r) as z:
                ee = z["ee"]
            head = json.loads(r.with_suffix(".json").read_text())
            ax.plot(
                ee[:, i],
                ee[:, j],
                color="tab:green" if head["success"] else "tab:red",
                lw=0.6,
                alpha=0.5,
                label="SIL reach trials (executed flange)" if k == 0 else None,
            )
        if model is not None:
            from pipeline.sim.reach import nominal_paths

            P = nominal_paths(model, np.array([x[0] for _, x, _ in demos.split()]), max_speed=0.3)
            for k in range(P.shape[1]):
                ax.plot(
                    P[:, k, i], P[:, k, j], "k--", lw=1.0, label="fitted SEDS rollouts" if k == 0 else None
                )
        ax.plot(*demos.attractor[[i, j]], "k*", ms=14)
        ax.set_xlabel("x [m]")
        ax.set_ylabel(lab)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    f = json.loads((out / "teach_loop.json").read_text()) if (out / "teach_loop.json").exists() else {}
    sil, inp = f.get("sil", {}), f.get("inprocess", {})
    fig.suptitle(
        f"teach -> ingest -> fit -> SIL: {f.get('teach', {}).get('demos')} demos recorded from joint_states, "
        f"K = {f.get('K')}; SIL lockstep {sil.get('successes')}/{sil.get('trials')}, in process "
        f"{inp.get('successes')}/{inp.get('trials')}"
    )
    fig.tight_layout()
    fig.savefig(out / "teach_loop.png", dpi=110)


if __name__ == "__main__":
    main()
