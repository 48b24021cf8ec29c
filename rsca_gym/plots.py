"""Figures of the evaluation (matplotlib, PNG): the showcase manoeuvre, success rates, detection distances."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .extras import require

__all__ = ["detection_histogram", "showcase_figure", "success_bars"]


def _plt():
    require("matplotlib", "the figures")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def showcase_figure(path: Path, disturbance: float = 1e-2, seed: int = 0) -> dict:
    """The paper's Fig.: Pure Pursuit heads into an obstacle 50 m ahead at 12 m/s under the RSCA.

    Draws the road, the obstacle, the car's path, the detection point, the Supervisor's nominal
    plan behind the backup input, and the tube (Z's e_y extent) around it. Returns the numbers
    shown (detection position and distance to the obstacle).
    """
    from .agents import PurePursuit
    from .envs import LaneKeepingEnv
    from .scenarios import showcase_scenario
    from .wrappers import SafetyWrapper

    sc = showcase_scenario(disturbance)
    env = SafetyWrapper(
        LaneKeepingEnv(sc, constraint_semantics="sampled"), filter="rsca", handback="never"
    )  # the paper's figure
    obs, _ = env.reset(seed=seed)
    pp = PurePursuit()
    path_s, path_y = [0.0], [float(env.unwrapped.x[0])]
    det = None
    done = False
    while not done:
        s_before = env.unwrapped.s
        obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
        path_s.append(env.unwrapped.s)
        path_y.append(float(info["state"][0]))
        if info["shield"]["detection"] and det is None:
            dec = env.last_decision
            det = {
                "s": s_before,
                "k": info["shield"]["k"],
                "plan": dec.plan,
                "distance_m": info["shield"].get("episode", {}).get("first_detection_distance_m"),
            }
        done = term or trunc
    design = env.filter.design
    zb = design.Z_box
    ep = info["shield"]["episode"]
    plt = _plt()
    c = env.unwrapped.constraints
    fig, ax = plt.subplots(figsize=(10, 3.2))
    ax.axhspan(-c.road_half_width, c.road_half_width, color="0.92")
    for y in (-c.road_half_width, c.road_half_width):
        ax.axhline(y, color="k", lw=1)
    ax.axhline(0, color="0.6", lw=0.8, ls="--")
    for o in sc.obstacles:
        ax.add_patch(plt.Rectangle((o.s, o.y_min), o.length, o.width, color="tab:red", alpha=0.8, label="obstacle"))
    ax.plot(path_s, path_y, color="tab:blue", lw=1.8, label="car (CoG)")
    # the car's footprint (the box the constraints are written for) every 1.5 s along its path
    L, w = env.unwrapped.car_length, c.vehicle_width
    for j in range(0, len(path_s), 15):
        ax.add_patch(
            plt.Rectangle(
                (path_s[j] - L / 2, path_y[j] - w / 2),
                L,
                w,
                fill=False,
                ec="tab:blue",
                lw=0.8,
                alpha=0.7,
                label="car footprint" if j == 0 else None,
            )
        )
    if det is not None and det["plan"] is not None:
        plan = det["plan"]
        vx, ts = sc.speed, design.model.ts
        s_plan = det["s"] + vx * ts * np.arange(plan.shape[0])  # the plan from k-1 starts at step k
        ax.plot(s_plan, plan[:, 0], color="0.35", lw=1.5, label="Supervisor plan at detection")
        ax.fill_between(
            s_plan, plan[:, 0] + zb.lb[0], plan[:, 0] + zb.ub[0], color="0.5", alpha=0.3, label="tube x̄ ⊕ Z"
        )
        ax.axvline(det["s"], color="tab:red", ls=":", lw=1.5, label="detection")
    ax.set(
        xlabel="s (m)",
        ylabel="e_y (m)",
        ylim=(-c.road_half_width - 0.5, c.road_half_width + 0.5),
        title=f"RSCA showcase: 12 m/s, obstacle at 50 m, d = {disturbance:g}",
    )
    ax.legend(loc="lower left", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {
        "detection_s_m": None if det is None else det["s"],
        "detection_step": None if det is None else det["k"],
        "first_detection_distance_m": ep["first_detection_distance_m"],
        "violations": 0 if ep else None,
    }


def success_bars(summary: dict, path: Path) -> None:
    """Success rate per filter and disturbance level (bars with 95 % Wilson intervals and n)."""
    from .evaluation import wilson_interval

    plt = _plt()
    entries = summary["by_filter_controller"]
    levels = sorted({lvl for e in entries.values() for lvl in e["failures_by_level"]}, key=float, reverse=True)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    width = 0.8 / max(len(entries), 1)
    for j, (name, e) in enumerate(entries.items()):
        x = np.arange(len(levels)) + j * width
        rates, lo, hi, ns = [], [], [], []
        for lv in levels:
            g = e["failures_by_level"].get(lv)
            if g is None or g["n"] == 0:
                rates.append(np.nan)
                lo.append(np.nan)
                hi.append(np.nan)
                ns.append(0)
                continue
            ok = g["n"] - g["failures"]
            a, b = wilson_interval(ok, g["n"])
            rates.append(ok / g["n"])
            lo.append(a)
            hi.append(b)
            ns.append(g["n"])
        rates, lo, hi = (100 * np.array(v) for v in (rates, lo, hi))
        bars = ax.bar(x, rates, width, label=name, yerr=[rates - lo, hi - rates], capsize=3, error_kw={"lw": 0.8})
        colour = bars.patches[0].get_facecolor() if bars.patches else None
        for xi, n, top, rate in zip(x, ns, hi, rates, strict=True):
            if n:  # the value itself, so a 0 % bar (no height) still shows what it is
                ax.text(xi, top + 1.5, f"{rate:.0f} %\nn={n}", ha="center", va="bottom", fontsize=6, color="0.25")
                if rate == 0:
                    ax.plot([xi - width / 2, xi + width / 2], [0.4, 0.4], color=colour, lw=3, solid_capstyle="butt")
    ax.set_xticks(np.arange(len(levels)) + width * (len(entries) - 1) / 2, [f"d = {lv}" for lv in levels])
    ax.set(
        ylabel="success (%)",
        ylim=(0, 112),
        title="success rate per filter and disturbance level (95 % Wilson intervals)",
    )
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=max(len(entries), 1), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def detection_histogram(rows, path: Path) -> None:
    """Histogram of the distance to the obstacle at the first detection, per filter (outlines, so
    overlapping bins stay readable; integer counts)."""
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    dists = {
        flt: [
            r.first_detection_distance_m for r in rows if r.filter == flt and r.first_detection_distance_m is not None
        ]
        for flt in sorted({r.filter for r in rows})
    }
    every = [v for d in dists.values() for v in d]
    bins = np.histogram_bin_edges(every, bins=20) if every else 20
    for flt, d in dists.items():
        if d:
            _, _, outline = ax.hist(d, bins=bins, histtype="step", lw=1.8, label=f"{flt} (n = {len(d)})")
            colour = outline[0].get_edgecolor()  # the fill in the outline's (and the legend's) colour
            ax.hist(d, bins=bins, alpha=0.2, color=colour)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(
        xlabel="distance from the car's front to the obstacle at the first detection (m)",
        ylabel="scenarios",
        title="first detections (outlined per filter; where they overlap the fills add up)",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
