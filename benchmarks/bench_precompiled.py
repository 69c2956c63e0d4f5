"""bench_robotics.py with the compiles overlapped: the issue-5 table in one short device call.

Phase 1 starts one ``bench_robotics.py`` process per item at once: each ``ours`` variant, and the
``env`` and ``brax`` parts whole. XLA's compile is mostly one thread and the GPU machine has 16
cores, so the items compile side by side and fill JAX's persistent compilation cache
(``JAX_COMPILATION_CACHE_DIR``, required); their timings, taken beside each other, are not used.
Phase 2 runs each item again, alone and in order, in a fresh process that loads its programs from
the cache; the table is phase 2's. One process per item in both phases: a process that has traced
one variant traces the next to a slightly different program (jax numbers its shared private
functions in order of first use), which misses the cache (seen on the CPU, session 39).

An item whose phase-1 process failed or ran out of ``--precompile-timeout`` is not timed (it would
compile from scratch inside its phase-2 limit); ``--budget`` bounds the whole script (``--out`` is
rewritten after every item, so a call stopped from outside keeps what was timed). Exit status 1 when
any item has no timing. Arguments it does not know go to bench_robotics.py in both phases (e.g.
``--ours-chunks 3 --brax-steps 4000000``).

    JAX_COMPILATION_CACHE_DIR=/tmp/jaxcache python benchmarks/bench_precompiled.py --parts ours,env,brax \\
        --ours-variants 'mi_off:mi.enabled=false|every64:mi.k={k};mi.every=64;...' --out bench.json --logs logs/
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
BENCH = os.path.join(HERE, "bench_robotics.py")
PARTS = ("ours", "env", "grad", "brax", "compile", "mi_parts")  # bench_robotics' parts


def parse(argv=None):
    sys.path.insert(0, HERE)
    import bench_robotics  # its defaults (stdlib imports only at module level)

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="ours", help="comma-separated bench_robotics parts, timed in this order")
    p.add_argument("--ours-variants", default=bench_robotics.parse([]).ours_variants,
                   help="bench_robotics' --ours-variants; each variant is one item")
    p.add_argument("--precompile-timeout", type=float, default=360.0, help="seconds for phase 1 (all items together)")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds for each item's timed run (phase 2)")
    p.add_argument("--budget", type=float, default=None,
                   help="seconds for the whole script: a timed run gets at most what is left, and an item is "
                        "not started with less than 30 s left (e.g. a device call's limit less the install)")
    p.add_argument("--out", required=True, help="merged JSON (info, rows), rewritten after every item")
    p.add_argument("--logs", required=True, help="folder for each process's JSON and log")
    args, rest = p.parse_known_args(argv)
    return args, rest


def items(parts, variants):
    """(label, bench_robotics arguments) per item, in the timed order."""
    out = []
    for part in parts:
        if part == "ours":
            out += [(v.partition(":")[0], ["--parts", "ours", "--ours-variants", v]) for v in variants.split("|") if v]
        else:
            out.append((part, ["--parts", part]))
    return out


def read_result(path):
    """A bench_robotics JSON as (rows, info), or (None, {}) (missing, unreadable, or without rows)."""
    try:
        with open(path) as f:
            got = json.load(f)
        rows = got["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        return None, {}
    info = got.get("info", {}) if isinstance(got.get("info"), dict) else {}
    return (rows if isinstance(rows, list) and rows else None), info


def spawn(args, json_path, log, env):
    """One bench_robotics process with ``args`` writing ``json_path``, its output into the open ``log``."""
    return subprocess.Popen([sys.executable, BENCH, *args, "--out", json_path], stdout=log,
                            stderr=subprocess.STDOUT, env=env)


def wait(p, timeout):
    try:
        return p.wait(timeout=max(timeout, 0.1))
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return "timeout"


def main(argv=None) -> int:
    args, rest = parse(argv)
    t_start = time.perf_counter()
    left = lambda: float("inf") if args.budget is None else args.budget - (time.perf_counter() - t_start)
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        print("bench_precompiled: set JAX_COMPILATION_CACHE_DIR (phase 2 loads what phase 1 compiled)", file=sys.stderr)
        return 2
    parts = [p for p in args.parts.split(",") if p]
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        print(f"bench_precompiled: unknown part(s) {', '.join(unknown)} (use {', '.join(PARTS)})", file=sys.stderr)
        return 2
    todo = items(parts, args.ours_variants)
    os.makedirs(args.logs, exist_ok=True)
    name = lambda phase, i: os.path.join(args.logs, f"{phase}_{i}_{todo[i][0]}")

    for i in range(len(todo)):  # an earlier run's results in the same folder are never read as this one's
        for phase in ("precompile", "bench"):
            if os.path.exists(name(phase, i) + ".json"):
                os.remove(name(phase, i) + ".json")

    # phase 1: all at once, memory not preallocated (several processes share the GPU); ours: one chunk
    env1 = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    t0 = time.perf_counter()
    procs = []
    for i, (label, extra) in enumerate(todo):
        json_path = name("precompile", i) + ".json"
        more = ["--ours-chunks", "1"] if extra[1] == "ours" else []
        log = open(name("precompile", i) + ".log", "w")
        procs.append((spawn([*extra, *rest, *more], json_path, log, env1), log))
    limit = min(args.precompile_timeout, left())
    phase1_rc = []
    for p, log in procs:
        phase1_rc.append(wait(p, limit - (time.perf_counter() - t0)))
        log.close()
    print(f"phase 1 (compile, {len(todo)} processes at once): {time.perf_counter() - t0:.0f} s", flush=True)

    info, rows = {}, []

    def save():
        with open(args.out, "w") as f:
            json.dump({"info": dict(info, precompiled=True), "rows": rows}, f, indent=1)

    for i, (label, extra) in enumerate(todo):
        part = extra[1]
        phase1, _ = read_result(name("precompile", i) + ".json")
        if phase1_rc[i] != 0 or phase1 is None or any("error" in r for r in phase1):
            why = "ran out of --precompile-timeout" if phase1_rc[i] == "timeout" else f"rc {phase1_rc[i]}"
            print(f"  {label}: phase 1 did not complete ({why}; see its log): not timed", flush=True)
            rows.append({"part": part, "label": label, "error": f"not compiled in phase 1 ({why})"})
            save()
            continue
        budget = min(args.timeout, left())
        if budget < 30:
            print(f"  {label}: {budget:.0f} s left of --budget: not timed", flush=True)
            rows.append({"part": part, "label": label, "error": "no time left in --budget"})
            save()
            continue
        t = time.perf_counter()
        with open(name("bench", i) + ".log", "w") as log:
            rc = wait(spawn([*extra, *rest], name("bench", i) + ".json", log, dict(os.environ)), budget)
        print(f"  {label}: timed run {time.perf_counter() - t:.0f} s (rc {rc})", flush=True)
        got, got_info = read_result(name("bench", i) + ".json")
        if got is None:
            rows.append({"part": part, "label": label, "error": f"timed run gave no result (rc {rc})"})
            save()
            continue
        info = got_info or info
        for j, r in enumerate(got):
            r = dict(r, label=label if part == "ours" else f"{label}:{r.get('env', r.get('label', j))}@{r.get('backend', '')}")
            if j < len(phase1):  # phase 1's compile (ours, env) or whole run (brax), side by side
                r["precompile_s"] = phase1[j].get("compile_s", phase1[j].get("total_s"))
            if rc != 0:
                r["timed_run_rc"] = rc  # a row written before its process failed or ran out of time
            rows.append(r)
        save()
    save()
    print_table(rows, info)
    return 1 if any("error" in r for r in rows) else 0


def print_table(rows, info):
    base = next((r["steps_per_s"] for r in rows if r.get("part") == "ours" and r.get("label") == "mi_off"
                 and "steps_per_s" in r), None)
    brax = next((r["steps_per_s"] for r in rows if r.get("part") == "brax" and "steps_per_s" in r), None)
    print(f"\n{info.get('device_kind', '?')}, jax {info.get('jax', '?')}, matmul precision {info.get('matmul_precision')}")
    print("| what | env steps/s | vs | phase 1: compile (brax: whole run), side by side | timed run: trace + cache "
          "load + warm-up (brax: whole run) |\n|---|---:|---|---:|---:|")
    for r in rows:
        what = {"ours": f"our PPO {r.get('label')}", "brax": "brax.training PPO (shim)",
                "env": f"env stepping {r.get('env')} x{r.get('envs')} ({r.get('backend')})"}.get(r.get("part"),
                                                                                           str(r.get("label")))
        if "steps_per_s" not in r:
            print(f"| {what} | ERROR {str(r.get('error', ''))[:100]} | | | |")
            continue
        vs = ""
        if r["part"] == "ours" and base and r["label"] != "mi_off":
            vs = f"MI term's cost {100 * (1 - r['steps_per_s'] / base):.1f}% of MI off"
        elif r["part"] == "ours" and brax:
            vs = f"{r['steps_per_s'] / brax:.2f}x brax.training"
        if "timed_run_rc" in r:
            vs += f" (its process ended rc {r['timed_run_rc']})"
        pc, load = r.get("precompile_s"), r.get("compile_s", r.get("total_s"))
        print(f"| {what} | {r['steps_per_s']:,.0f} | {vs} | {f'{pc:.0f} s' if pc is not None else '-'} | "
              f"{f'{load:.0f} s' if load is not None else '-'} |")


if __name__ == "__main__":
    sys.exit(main())
