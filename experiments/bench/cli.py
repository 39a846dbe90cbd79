"""The command line of ``python -m experiments.bench``: the flags, which section runs, and what
is printed (``--json``: the figures as one JSON object, last line)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from launch import catalog

from .inbox import inbox_section, print_inbox
from .runtime import in_process_steps, runtime_episode
from .swarm import SWARM_SIZES, print_swarm, swarm_section
from .viewer import TOGGLE_S, viewing_cost

DESCRIPTION = "What the distributed runtime costs, measured in one run."


def _ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1e3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench", description=DESCRIPTION)
    p.add_argument("--quick", action="store_true", help="10 s episodes instead of 60 s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object too")
    p.add_argument("--viewing", action="store_true",
                   help="only section 3: what run.mcap and a live viewer cost the pentagon-infinite episode")
    p.add_argument("--reps", type=int, default=3, help="--viewing: episodes per configuration; --headline: runtime pairs (default 3)")
    p.add_argument("--inbox", action="store_true",
                   help="only the inbox section: zenoh callbacks against channel pumps in agent-like processes")
    p.add_argument("--swarm", action="store_true",
                   help="only the swarm section: start-up, PSS and per-step cost at 5, 30, 100 agents")
    p.add_argument("--sizes", default=",".join(map(str, SWARM_SIZES)), metavar="N,N,...",
                   help="team sizes of the swarm section")
    p.add_argument("--repeats", type=int, default=1, help="episodes per size in the swarm section")
    p.add_argument("--headline", action="store_true",
                   help="the speed targets side by side: the kernel against its numpy baseline, the runtime "
                        "against the in-process episode, start-up and teardown, cold compilation")
    args = p.parse_args(argv)
    if args.headline:
        from . import headline
        return headline.main(args)
    if args.inbox:
        section = inbox_section()
        print_inbox(section)
        if args.json:
            print(json.dumps(section))
        return 0
    if args.swarm:
        section = swarm_section(tuple(int(x) for x in args.sizes.split(",")), args.repeats)
        print_swarm(section)
        if args.json:
            print(json.dumps(section))
        return 0
    duration = 10.0 if args.quick else 60.0
    steps = int(round(duration / 0.1))
    if args.viewing:
        print(f"viewing cost, pentagon-infinite, {duration:g} s lockstep, infinite controller, "
              f"{args.reps} episodes per configuration", flush=True)
        v = viewing_cost(args.seed, duration, args.reps)
        w = v["stepping_wall_s"]
        print(f"  stepping wall median: no mcap {w['no_mcap']:.2f} s, mcap {w['mcap']:.2f} s, "
              f"mcap + viewer {w['viewer']:.2f} s")
        print(f"  MCAP writing: {v['mcap_write_cpu_s'] * 1e3:.0f} ms CPU for {v['rows']} rows = "
              f"{100 * v['mcap_write_ratio']:.2f} % of the stepping wall (target <= 3 %); "
              f"end to end {100 * v['mcap_end_to_end_ratio']:+.1f} %")
        print(f"  viewer attached (WebSocket client on every channel, {v['ws_messages_median']:.0f} messages): "
              f"{100 * v['viewer_ratio']:+.1f} % stepping wall (target <= 5 %); the viewer process used "
              f"{100 * v['viewer_cpu_share']:.1f} % of one core over the episode (nice 10)")
        tog = v["viewer_toggled_ratio"] + v["world_tap_ratio"]
        print(f"  within one run (the viewer process stopped and resumed every {TOGGLE_S:g} s; same machine speed): "
              f"viewer running {100 * v['viewer_toggled_ratio']:+.1f} % mean step (per run: "
              + ", ".join(f"{100 * x:+.1f}" for x in v["viewer_toggled_reps"]) + " %), plus the world's "
              f"record lines for viewers {100 * v['world_tap_ratio']:.2f} % = {100 * tog:+.1f} % "
              f"(target <= 5 %: {'met' if tog <= 0.05 else 'NOT met'})")
        if args.json:
            print(json.dumps(v))
        return 0

    plan = catalog.plan("pentagon-infinite", controller="reference", seed=args.seed)
    in_process_steps(plan, "reference", 20)  # imports, caches
    base = in_process_steps(plan, "reference", steps)
    ref = runtime_episode("pentagon-infinite", "reference", duration, args.seed)
    rt = ref["per_step"]
    print(f"lockstep, 5 agents, reference, {steps} steps")
    print(f"  in-process baseline (no transport): median {_ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(base, 99):.3f} ms/step")
    print(f"  runtime over zenoh (6 processes):   median {_ms(rt, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99):.3f} ms/step")
    print(f"  transport overhead:                 median {_ms(rt, 50) - _ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99) - _ms(base, 99):.3f} ms/step")

    inf = runtime_episode("pentagon-infinite", "infinite", duration, args.seed)
    target = duration / 10.0
    print(f"pentagon-infinite, {duration:g} s simulated ({inf['steps']} steps), infinite controller")
    print(f"  stepping wall {inf['stepping_wall']:.2f} s (target <= {target:g} s: "
          f"{'met' if inf['stepping_wall'] <= target else 'NOT met'}), "
          f"{duration / inf['stepping_wall']:.1f}x real time; "
          f"median {_ms(inf['per_step'], 50):.2f} ms/step, p99 {_ms(inf['per_step'], 99):.2f} ms/step")
    print(f"  whole launch incl. start-up and shutdown {inf['total_wall']:.2f} s; "
          f"agent compute median {inf['metrics'].get('compute_ms_median')} ms, "
          f"p99 {inf['metrics'].get('compute_ms_p99')} ms")
    if args.json:
        print(json.dumps({
            "baseline_ms_median": _ms(base, 50), "baseline_ms_p99": _ms(base, 99),
            "runtime_ms_median": _ms(rt, 50), "runtime_ms_p99": _ms(rt, 99),
            "episode_stepping_wall_s": inf["stepping_wall"], "episode_total_wall_s": inf["total_wall"],
            "episode_steps": inf["steps"]}))
    return 0

