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
compile from scratch inside its phase-2 limit). Arguments it does not know go to bench_robotics.py
in both phases (e.g. ``--ours-chunks 3 --brax-steps 4000000``).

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


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="ours", help="comma-separated bench_robotics parts, timed in this order")
    p.add_argument("--ours-variants", default="mi_off:mi.enabled=false|mi_on:mi.enabled=true;mi.k={k}",
                   help="bench_robotics' --ours-variants; each variant is one item")
    p.add_argument("--precompile-timeout", type=float, default=360.0, help="seconds for phase 1 (all items together)")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds for each item's timed run (phase 2)")
    p.add_argument("--out", required=True, help="merged JSON (info, rows)")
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


def first_row_ok(path) -> bool:
    try:
        rows = json.load(open(path))["rows"]
    except (OSError, ValueError, KeyError):
        return False
    return bool(rows) and not any("error" in r for r in rows)


def spawn(label, extra, rest, json_path, log_path, env):
    cmd = [sys.executable, os.path.join(HERE, "bench_robotics.py"), *extra, *rest, "--out", json_path]
    return subprocess.Popen(cmd, stdout=open(log_path, "w"), stderr=subprocess.STDOUT, env=env)


def main(argv=None) -> int:
    args, rest = parse(argv)
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        print("bench_precompiled: set JAX_COMPILATION_CACHE_DIR (phase 2 loads what phase 1 compiled)", file=sys.stderr)
        return 2
    parts = [p for p in args.parts.split(",") if p]
    todo = items(parts, args.ours_variants)
    os.makedirs(args.logs, exist_ok=True)
    name = lambda phase, i: os.path.join(args.logs, f"{phase}_{i}_{todo[i][0]}")

    # phase 1: all at once, memory not preallocated (several processes share the GPU); ours: one chunk
    env1 = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    t0 = time.perf_counter()
    procs = []
    for i, (label, extra) in enumerate(todo):
        more = ["--ours-chunks", "1"] if extra[1] == "ours" else []
        procs.append(spawn(label, extra, rest + more, name("precompile", i) + ".json", name("precompile", i) + ".log", env1))
    for p in procs:
        left = args.precompile_timeout - (time.perf_counter() - t0)
        try:
            p.wait(timeout=max(left, 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    print(f"phase 1 (compile, {len(todo)} processes at once): {time.perf_counter() - t0:.0f} s", flush=True)

    info, rows = {}, []
    for i, (label, extra) in enumerate(todo):
        pre = name("precompile", i) + ".json"
        if not first_row_ok(pre):
            print(f"  {label}: not compiled within --precompile-timeout (or failed; see its log): not timed", flush=True)
            rows.append({"part": extra[1], "label": label, "error": "not compiled in phase 1"})
            continue
        t = time.perf_counter()
        p = spawn(label, extra, rest, name("bench", i) + ".json", name("bench", i) + ".log", dict(os.environ))
        try:
            rc = p.wait(timeout=args.timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            rc = "timeout"
        print(f"  {label}: timed run {time.perf_counter() - t:.0f} s (rc {rc})", flush=True)
        try:
            got = json.load(open(name("bench", i) + ".json"))
        except (OSError, ValueError):
            rows.append({"part": extra[1], "label": label, "error": f"timed run gave no result (rc {rc})"})
            continue
        info = got.get("info", info)
        phase1 = json.load(open(pre))["rows"]
        for j, r in enumerate(got["rows"]):
            if j < len(phase1) and "compile_s" in phase1[j]:
                r["precompile_compile_s"] = phase1[j]["compile_s"]
            rows.append(dict(r, label=r.get("label", r.get("env", label))))
    with open(args.out, "w") as f:
        json.dump({"info": dict(info, precompiled=True), "rows": rows}, f, indent=1)
    print_table(rows, info)
    return 0


def print_table(rows, info):
    base = next((r["steps_per_s"] for r in rows if r.get("part") == "ours" and r.get("label") == "mi_off"
                 and "steps_per_s" in r), None)
    brax = next((r["steps_per_s"] for r in rows if r.get("part") == "brax" and "steps_per_s" in r), None)
    print(f"\n{info.get('device_kind', '?')}, jax {info.get('jax', '?')}, matmul precision {info.get('matmul_precision')}")
    print("| what | env steps/s | vs | compile (phase 1, side by side) | load + warm-up (timed run) |\n|---|---:|---|---:|---:|")
    for r in rows:
        what = {"ours": f"our PPO {r.get('label')}", "brax": "brax.training PPO (shim)",
                "env": f"env stepping {r.get('env')} x{r.get('envs')}"}.get(r.get("part"), str(r.get("label")))
        if "steps_per_s" not in r:
            print(f"| {what} | ERROR {str(r.get('error', ''))[:100]} | | | |")
            continue
        vs = ""
        if r["part"] == "ours" and base and r["label"] != "mi_off":
            vs = f"MI term's cost {100 * (1 - r['steps_per_s'] / base):.1f}% of MI off"
        elif r["part"] == "ours" and brax:
            vs = f"{r['steps_per_s'] / brax:.2f}x brax.training"
        pc = r.get("precompile_compile_s")
        load = r.get("compile_s", r.get("total_s"))
        print(f"| {what} | {r['steps_per_s']:,.0f} | {vs} | {f'{pc:.0f} s' if pc else '-'} | "
              f"{f'{load:.0f} s' if load is not None else '-'} |")


if __name__ == "__main__":
    sys.exit(main())
