"""Run the paper's scenario experiment (Sec. VI) under any filters and operating controllers.

Every filter runs on the same scenarios with the same disturbance sequences (common random
numbers), and the table reports what the paper reports: success rates with 95 % Wilson
intervals, failures by disturbance level and obstacle size, intervention statistics, how often
(and by how many steps) the RSCA intervened earlier than the SCA, and certify solve times.

    rsca-evaluate                                        # the paper's 120 scenarios, Pure Pursuit
    rsca-evaluate --n 10000 --seed 1 --workers 2         # a larger set
    rsca-evaluate --scenarios multi --filters rsca,sca,none   # 2-4 obstacles per layout
    rsca-evaluate --scenarios traffic --filters rsca,sca,none # slower cars with uncertain speeds
    rsca-evaluate --controllers pure-pursuit,ppo:runs/ppo_rsca --plots figures/

(``python evaluate.py`` and ``python -m rsca_gym.evaluate`` are the same command.)
Success = no constraint violation and the Controller MPC feasible after every detection, over
the episodes the shield accepted; an episode the shield refuses at reset (no verified safe
continuation: a blocked road, a gap narrower than the tube) is counted as refused.
The JSON (``--json PATH``) holds ``"summary"`` and ``"scenarios"`` (one row per scenario, filter
and controller) and no wall-clock numbers, so the same seed gives byte-identical JSON whatever
``--workers`` or ``--backend``; solve times are printed in the table only.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

from rsca_gym.cli._args import CLIParser, positive_int, seed_int
from rsca_gym.extras import require

SCENARIO_FAMILIES = ("paper", "multi", "traffic", "slalom", "gap", "dense", "boxed-in")


def build_parser() -> argparse.ArgumentParser:
    from rsca_gym.wrappers import FILTERS

    ap = CLIParser(prog="rsca-evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--filters", default="rsca,sca", help=f"comma-separated: {', '.join(FILTERS)} (default rsca,sca)")
    ap.add_argument(
        "--controllers",
        default="pure-pursuit",
        help="comma-separated: pure-pursuit, random, adversarial, ppo:PATH (default pure-pursuit)",
    )
    ap.add_argument(
        "--scenarios",
        choices=SCENARIO_FAMILIES,
        default="paper",
        help="scenario family: the paper's Sec. VI (default), multi-obstacle layouts, traffic (1-3 slower "
        "cars in three lanes), or the layouts of issue 24: slalom, gap (narrow gaps), dense (5-8 obstacles "
        "close together), boxed-in (slower cars on both sides); --n and --seed size it",
    )
    ap.add_argument("--n", type=positive_int, default=120, help="number of scenarios (default 120, the paper's)")
    ap.add_argument(
        "--seed", type=seed_int, default=0, help="seed of the scenario set and the disturbances (default 0)"
    )
    ap.add_argument(
        "--disturbance-mode",
        choices=["uniform", "vertex"],
        default="uniform",
        help="disturbance sampler (default uniform, the paper)",
    )
    ap.add_argument(
        "--obstacle-speed-mode",
        choices=["uniform", "constant"],
        default="uniform",
        help="moving obstacles' speeds: drawn in their range each step (default) or constant",
    )
    ap.add_argument(
        "--semantics",
        choices=["continuous", "sampled"],
        default=None,
        help="constraints over every whole step (continuous) or at the sampling instants only (sampled, the "
        "paper); default: sampled for --scenarios paper (the reproduction), continuous otherwise",
    )
    ap.add_argument(
        "--handback",
        choices=["never", "certified"],
        default="never",
        help="Controller hand-back policy (default never, the paper)",
    )
    ap.add_argument("--workers", type=positive_int, default=1, help="local worker processes (default 1)")
    ap.add_argument("--backend", choices=["local", "ray"], default="local", help="execution backend (default local)")
    ap.add_argument("--ray-address", default=None, help="Ray cluster address (default: a local Ray)")
    ap.add_argument("--json", type=Path, default=None, help="write summary and per-scenario rows to this JSON file")
    ap.add_argument("--csv", type=Path, default=None, help="write the per-scenario rows to this CSV file")
    ap.add_argument("--plots", type=Path, default=None, help="write the figures (PNG) to this folder")
    ap.add_argument("--overwrite", action="store_true", help="replace existing --json, --csv or --plots files")
    ap.add_argument(
        "--showcase-sweep",
        action="store_true",
        help="print the showcase's detection distance (CoG and front) against obstacle width and car length, then exit",
    )
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return ap


def _parse_list(text: str, what: str, allowed=None) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ValueError(f"--{what} is empty")
    for it in items:
        if allowed is not None and it not in allowed:
            raise ValueError(f"--{what}: unknown {what[:-1]} {it!r}; choose from {', '.join(allowed)}")
    return items


def _check_controllers(names: list[str]) -> None:
    for c in names:
        if c in ("pure-pursuit", "random", "adversarial"):
            continue
        if c.startswith("ppo:"):
            require("stable_baselines3", "--controllers ppo:PATH")
            p = Path(c[4:])
            if not (p / "model.zip").exists() and not (p.is_file() and p.suffix == ".zip"):
                raise ValueError(f"--controllers: no trained policy at {p} (expected {p / 'model.zip'})")
            continue
        raise ValueError(
            f"--controllers: unknown controller {c!r}; choose from pure-pursuit, random, adversarial, ppo:PATH"
        )


PLOT_FILES = ("showcase.png", "success_rates.png", "detection_distances.png")


def _writable(path: Path, flag: str) -> None:
    """``path`` can be created: its nearest existing ancestor is a writable folder."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    try:  # a probe file: permissions alone say nothing for root or a read-only mount
        if not parent.is_dir():
            raise OSError("not a folder")
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        raise ValueError(f"--{flag} {path}: cannot write into {parent} ({exc.strerror or exc})") from None


def _check_outputs(args) -> None:
    """Every output path before any work: writable, and not replaced without ``--overwrite``."""
    if args.plots is not None:
        require("matplotlib", "--plots")
        if args.plots.exists() and not args.plots.is_dir():
            raise ValueError(f"--plots {args.plots} is a file: give a folder for the figures")
        _writable(args.plots / PLOT_FILES[0], "plots")
        there = [f for f in PLOT_FILES if (args.plots / f).exists()]
        if there and not args.overwrite:
            raise ValueError(f"--plots {args.plots} already holds {', '.join(there)}: pass --overwrite to replace them")
    for flag in ("json", "csv"):
        path = getattr(args, flag)
        if path is None:
            continue
        if path.is_dir():
            raise ValueError(f"--{flag} {path} is a folder: give a file name")
        _writable(path, flag)
        if path.exists() and not args.overwrite:
            raise ValueError(f"--{flag} {path} exists: pass --overwrite to replace it")


_ENV_CACHE: dict = {}


def _run_local(job):
    from rsca_gym.evaluation import run_job

    return run_job(job, _ENV_CACHE)


def _run_chunk(jobs):
    return [_run_local(j) for j in jobs]


def execute(jobs, workers: int, backend: str, ray_address: str | None, progress: bool):
    """Run the jobs; the result order is the job order whatever the backend."""
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="episodes", disable=not progress, file=sys.stderr)
    results = []
    if backend == "ray":
        try:
            import ray
        except ImportError:
            raise ValueError("--backend ray needs Ray: pip install 'rsca-gym[ray]'") from None
        ray.init(address=ray_address, ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(_run_chunk)
        chunks = [jobs[i : i + 20] for i in range(0, len(jobs), 20)]
        refs = [remote.remote(c) for c in chunks]
        by_ref = dict(zip(refs, range(len(refs)), strict=True))
        done_chunks: dict = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                done_chunks[by_ref[r]] = ray.get(r)
                bar.update(len(done_chunks[by_ref[r]]))
        for i in range(len(chunks)):
            results.extend(done_chunks[i])
    elif workers > 1:
        import multiprocessing as mp

        ctx = mp.get_context("forkserver")
        with ctx.Pool(workers) as pool:
            for r in pool.imap(_run_local, jobs, chunksize=4):
                results.append(r)
                bar.update(1)
    else:
        for j in jobs:
            results.append(_run_local(j))
            bar.update(1)
    bar.close()
    return results


def _pct(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None else f"{100 * v:.{digits}f}%"


def _mm(v: float) -> str:
    return f"{1000 * v:.2f} mm"


LEGEND = """columns: n = scenarios; refused = episodes the shield refused at reset (no verified safe
continuation); success = share of the accepted episodes with no constraint violation and the
Controller feasible after every detection, with its 95 % Wilson interval; fail 1e-2/1e-3/1e-4 =
failed accepted episodes per disturbance level; intervened = share of all steps on which the
applied input was not the controller's; det/scen = detections per accepted episode; dist@det =
median distance from the car's front to the next obstacle at the first detection."""


def format_table(summary: dict, timing: dict) -> str:
    lines = []
    head = (
        f"{'filter/controller':28s} {'n':>5s} {'refused':>7s} {'success':>8s} {'95% CI':>17s} "
        f"{'fail 1e-2/1e-3/1e-4':>20s} {'intervened':>10s} {'det/scen':>8s} {'dist@det':>9s}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for name, e in summary["by_filter_controller"].items():
        fl = e["failures_by_level"]
        fails = "/".join(str(fl[k]["failures"]) if k in fl else "-" for k in ("0.01", "0.001", "0.0001"))
        lo, hi = e["success_ci95"]
        ci = "n/a" if e["success_rate"] is None else f"[{100 * lo:6.2f}, {100 * hi:6.2f}]%"
        dist = e["first_detection_distance_m_median"]
        dps = e["detections_per_scenario"]
        lines.append(
            f"{name:28s} {e['scenarios']:5d} {e['refused']:7d} {_pct(e['success_rate']):>8s} {ci:>17s} "
            f"{fails:>20s} {_pct(e['intervened_share'], 1):>10s} {'n/a' if dps is None else f'{dps:.2f}':>8s} "
            f"{'-' if dist is None else f'{dist:.2f} m':>9s}"
        )
    lines.append(LEGEND)
    lines.append("")
    lines.append("the paper's measure (Controller MPC feasible after every detection) and violation depth:")
    for name, e in summary["by_filter_controller"].items():
        if e["filter"] == "none":
            feasible = "n/a (no shield)"
        else:
            lo, hi = e["controller_feasible_ci95"]
            feasible = f"{_pct(e['controller_feasible_rate'], 1)} [{100 * lo:.1f}, {100 * hi:.1f}]%"
        depth = (
            "no violations"
            if not e["violations"]
            else f"{e['violations']} violating steps, depth median {_mm(e['violation_depth_m_median'])}, "
            f"max {_mm(e['violation_depth_m_max'])}"
        )
        lines.append(f"  {name:26s} controller feasible {feasible}; {depth}")
    lines.append("")
    lines.append("failures (of accepted episodes) by obstacle width / length:")
    for name, e in summary["by_filter_controller"].items():
        w = ", ".join(f"{b}: {v['failures']}/{v['n']}" for b, v in e["failures_by_obstacle_width"].items())
        ln = ", ".join(f"{b}: {v['failures']}/{v['n']}" for b, v in e["failures_by_obstacle_length"].items())
        lines.append(f"  {name:26s} width {w}; length {ln}")
    lines.append("")
    lines.append("failure measures side by side (share of accepted episodes, 95 % Wilson interval; count by level):")
    for name, e in summary["by_filter_controller"].items():
        parts = []
        for key, what in (
            ("controller_infeasible", "Controller infeasible after a detection"),
            ("violated", "any violation"),
        ):
            m = e[key]
            # the levels in the table's order (1e-2, 1e-3, 1e-4), each named: the JSON keys sort ascending
            order = sorted(m["by_level"], key=float, reverse=True)
            lv = ", ".join(f"{float(k):.0e}".replace("e-0", "e-") + f": {m['by_level'][k]['count']}" for k in order)
            parts.append(
                f"{what} {m['count']}/{m['n']} = {_pct(m['rate'], 1)} [{100 * m['ci95'][0]:.1f}, {100 * m['ci95'][1]:.1f}]% ({lv})"
            )
        lines.append(f"  {name:26s} " + "; ".join(parts))
    for key, e in summary["earlier_intervention"].items():
        lines.append("")
        sh = e["rsca_earlier_level_shares"]
        shares = ", ".join(f"{k}: {100 * sh[k]:.0f}%" for k in sorted(sh, key=float, reverse=True))
        lo, hi = e["rsca_earlier_ci95"]
        lines.append(
            f"RSCA intervened earlier than {key}: {e['rsca_earlier']}/{e['scenarios_compared']} scenarios "
            f"({100 * e['rsca_earlier_share']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]%; paper: 13 %), by steps "
            f"{e['rsca_earlier_by_steps']}; share by level {shares} (paper: 75 / 19 / 6 %); "
            f"same step {e['same_step']}, later {e['rsca_later']}"
        )
    if timing:
        lines.append("")
        lines.append(
            "solve time per step (wall clock, this run): "
            + "; ".join(f"{f}: median {t['median_us']:.0f} us, p99 {t['p99_us']:.0f} us" for f, t in timing.items())
        )
    return "\n".join(lines)


def format_sweep(rows: list[dict]) -> str:
    """The showcase sweep as a Markdown table: CoG / front distance (m) at the first detection."""
    lengths = sorted({r["car_length_m"] for r in rows})
    widths = sorted({r["obstacle_width_m"] for r in rows})
    cell = {(r["car_length_m"], r["obstacle_width_m"]): r for r in rows}
    lines = [
        "first detection before the obstacle, CoG / front bumper (m); 12 m/s, obstacle 50 m ahead, d = 1e-2, "
        "Pure Pursuit (paper: 11.3 m)",
        "| car length \\ obstacle width | " + " | ".join(f"{w:g} m" for w in widths) + " |",
        "|---|" + "---|" * len(widths),
    ]
    for L in lengths:
        cells = []
        for w in widths:
            r = cell[(L, w)]
            cog = r["cog_distance_m"]
            cells.append("no detection" if cog is None else f"{cog:.2f} / {r['front_distance_m']:.2f}")
        lines.append(f"| {L:g} m | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _scenarios(args):
    from tqdm import tqdm

    from rsca_gym.scenarios import FAMILIES, multi_obstacle_scenarios, paper_scenarios, traffic_scenarios

    checked = args.scenarios in ("paper", "traffic")
    desc = "drawing scenarios" + (" (each start checked by the shield)" if checked else "")
    with tqdm(total=args.n, desc=desc, disable=args.no_progress, file=sys.stderr) as bar:
        if args.scenarios == "paper":
            return paper_scenarios(n=args.n, seed=args.seed, callback=lambda i: bar.update(1))
        if args.scenarios == "traffic":
            return traffic_scenarios(n=args.n, seed=args.seed, callback=lambda i: bar.update(1))
        make = FAMILIES.get(args.scenarios, multi_obstacle_scenarios)
        out = make(n=args.n, seed=args.seed)
        bar.update(args.n)
        return out


def main(argv: list[str] | None = None) -> int:
    from rsca_gym.wrappers import FILTERS

    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        filters = _parse_list(args.filters, "filters", FILTERS)
        controllers = _parse_list(args.controllers, "controllers")
        _check_controllers(controllers)
        _check_outputs(args)
    except ValueError as exc:
        ap.error(str(exc))

    from rsca_gym.evaluation import Job, showcase_sweep, summarize, timing_summary

    if args.showcase_sweep:
        print(format_sweep(showcase_sweep()))
        return 0

    scenarios = _scenarios(args)
    semantics = args.semantics or ("sampled" if args.scenarios == "paper" else "continuous")
    base = 1_000_003 * args.seed
    jobs = [
        Job(
            i,
            sc,
            f,
            c,
            seed=base + i,
            disturbance_mode=args.disturbance_mode,
            handback=args.handback,
            obstacle_speed_mode=args.obstacle_speed_mode,
            constraint_semantics=semantics,
        )
        for i, sc in enumerate(scenarios)
        for f in filters
        for c in controllers
    ]
    try:
        rows = execute(jobs, args.workers, args.backend, args.ray_address, not args.no_progress)
    except ValueError as exc:
        ap.error(str(exc))
    except KeyboardInterrupt:
        print(
            "\ninterrupted: nothing written (the table and files need every episode); rerun to evaluate",
            file=sys.stderr,
        )
        return 130
    summary = summarize(rows)
    # the tables list the filters and controllers in the order given (the JSON sorts its keys anyway)
    given = {f"{f}/{c}": i for i, (f, c) in enumerate((f, c) for f in filters for c in controllers)}
    table = summary["by_filter_controller"]
    summary["by_filter_controller"] = dict(sorted(table.items(), key=lambda kv: given.get(kv[0], len(given))))
    summary["config"] = {
        "n": args.n,
        "seed": args.seed,
        "scenarios": args.scenarios,
        "filters": filters,
        "controllers": controllers,
        "disturbance_mode": args.disturbance_mode,
        "obstacle_speed_mode": args.obstacle_speed_mode,
        "handback": args.handback,
    }
    if semantics != "sampled":  # (the paper's JSON keeps its bytes)
        summary["config"]["constraint_semantics"] = semantics
    print(format_table(summary, timing_summary(rows)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({"summary": summary, "scenarios": [r.to_json() for r in rows]}, indent=1, sort_keys=True)
        )
        print(f"\nwrote {args.json} (summary and {len(rows)} rows)")
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0].to_json()))
            w.writeheader()
            w.writerows(r.to_json() for r in rows)
        print(f"wrote {args.csv} ({len(rows)} rows)")
    if args.plots:
        from rsca_gym.plots import detection_histogram, showcase_figure, success_bars

        args.plots.mkdir(parents=True, exist_ok=True)
        info = showcase_figure(args.plots / "showcase.png")
        success_bars(summary, args.plots / "success_rates.png")
        detection_histogram(rows, args.plots / "detection_distances.png")
        print(
            f"wrote showcase.png, success_rates.png, detection_distances.png in {args.plots}/ "
            f"(showcase: detection {info['first_detection_distance_m']:.2f} m before the obstacle)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
