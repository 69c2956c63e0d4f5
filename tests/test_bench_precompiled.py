"""benchmarks/bench_precompiled.py's orchestration, with a stand-in for bench_robotics.py (no JAX):
phase 1 runs every item at once (ours with one chunk), phase 2 times only the items phase 1 completed,
each alone, and the merged JSON and exit status say which items have no timing."""

import importlib.util
import json
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FAKE = textwrap.dedent('''
    import json, sys
    argv = sys.argv[1:]
    out = argv[argv.index("--out") + 1]
    part = argv[argv.index("--parts") + 1]
    phase1 = argv[-3:-2] == ["1"] and "--ours-chunks" in argv  # bench_precompiled appends --ours-chunks 1 last
    label = argv[argv.index("--ours-variants") + 1].partition(":")[0] if part == "ours" else part
    if label == "broken" and phase1:
        sys.exit(3)  # a variant whose compile fails: no JSON
    chunks = [argv[i + 1] for i, a in enumerate(argv) if a == "--ours-chunks"]
    speed = {"mi_off": 400.0, "mi_on": 300.0}.get(label, 1000.0)
    row = {"part": part, "label": label, "steps_per_s": speed, "compile_s": 5.0 if phase1 else 1.0, "chunks": chunks[-1:]}
    if part == "env":
        row.update(env="brax_ant", backend="mjx", envs=8)
    json.dump({"info": {"device_kind": "fake"}, "rows": [row]}, open(out, "w"))
''')


def _load():
    spec = importlib.util.spec_from_file_location("bench_precompiled", ROOT / "benchmarks" / "bench_precompiled.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_phase_two_times_what_phase_one_compiled_and_reports_the_rest(tmp_path, monkeypatch, capsys):
    bench = _load()
    fake = tmp_path / "fake_bench.py"
    fake.write_text(FAKE)
    monkeypatch.setattr(bench, "BENCH", str(fake))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "cache"))
    logs, out = tmp_path / "logs", tmp_path / "bench.json"
    logs.mkdir()
    (logs / "bench_2_broken.json").write_text(json.dumps({"rows": [{"part": "ours", "steps_per_s": 1.0}]}))  # stale
    rc = bench.main(["--parts", "ours,env", "--ours-variants", "mi_off:a|mi_on:b|broken:c", "--ours-chunks", "3",
                     "--out", str(out), "--logs", str(logs)])
    assert rc == 1  # one item has no timing
    rows = {r["label"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"mi_off", "mi_on", "broken", "env:brax_ant@mjx"}
    assert rows["mi_off"]["chunks"] == ["3"] and rows["mi_off"]["compile_s"] == 1.0  # the timed run, not phase 1's
    assert rows["mi_off"]["precompile_s"] == 5.0
    assert "error" in rows["broken"] and "steps_per_s" not in rows["broken"]  # the stale JSON was not read
    assert not (logs / "bench_2_broken.json").exists()
    table = capsys.readouterr().out
    assert "MI term's cost 25.0% of MI off" in table and "ERROR not compiled in phase 1 (rc 3)" in table


def test_unknown_part_or_missing_cache_fails_in_one_line(tmp_path, monkeypatch, capsys):
    bench = _load()
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert bench.main(["--out", str(tmp_path / "o.json"), "--logs", str(tmp_path)]) == 2
    assert "set JAX_COMPILATION_CACHE_DIR" in capsys.readouterr().err
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "cache"))
    assert bench.main(["--parts", "ours,envs", "--out", str(tmp_path / "o.json"), "--logs", str(tmp_path)]) == 2
    assert "unknown part(s) envs" in capsys.readouterr().err
