"""benchmarks/run_curve.py: a run's metrics.csv -> curve.json and its per-window table."""

import importlib.util
import json
from pathlib import Path

import pytest

from mipriv.loggers import MetricsCSV

ROOT = Path(__file__).resolve().parents[1]


def _load_run_curve():
    spec = importlib.util.spec_from_file_location("run_curve", ROOT / "benchmarks" / "run_curve.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


run_curve = _load_run_curve()


def _write_run(run_dir: Path, arms=("constrained",), clip=None, iterations=6):
    run_dir.mkdir(parents=True, exist_ok=True)
    log = MetricsCSV(run_dir / "metrics.csv", horizon=0)
    rows = []
    for arm in arms:
        for i in range(iterations):
            rows.append({"arm": arm, "seed": 0, "iteration": i, "return": float(i), "lam": 0.1 * i,
                         "mi_batch": 0.01 * i, "entropy": -1.0 - i, "approx_kl": [0.01, 0.2, 0.03, 0.04, 0.05, 0.5][i % 6],
                         "kl_stopped_steps": float(i % 2), "mi_grad_norm": [0.0, 3.0, 12.0][i % 3],
                         "not_a_curve_key": 7.0})
    log.write(rows)
    log.close()
    (run_dir / "config.yaml").write_text("mi:\n  max_grad_norm: %s\n" % ("null" if clip is None else clip))
    return run_dir


def test_curve_keeps_the_curve_columns_of_one_member_by_iteration(tmp_path):
    run = _write_run(tmp_path / "run", arms=("constrained", "unconstrained"))
    curve, arm, seed = run_curve.load_curve(run, arm="unconstrained")
    assert (arm, seed) == ("unconstrained", 0)
    assert [r["iteration"] for r in curve] == [0, 1, 2, 3, 4, 5]
    assert "not_a_curve_key" not in curve[0] and curve[3]["return"] == 3.0
    with pytest.raises(run_curve.CurveError, match="several members match"):
        run_curve.load_curve(run)  # two arms, none named
    with pytest.raises(run_curve.CurveError, match="no member matches"):
        run_curve.load_curve(run, arm="missing")
    with pytest.raises(run_curve.CurveError, match="missing or empty"):
        run_curve.load_curve(tmp_path / "nowhere")


def test_window_summary_counts_kl_stops_and_mi_gradients_over_the_clip(tmp_path):
    run = _write_run(tmp_path / "run", clip=10.0)
    curve, _, _ = run_curve.load_curve(run)
    first, second = run_curve.summarize(curve, [(0, 3), (3, 6)], run_curve.run_mi_clip(run))
    assert first["n"] == 3 and first["return"] == pytest.approx(1.0) and first["lam_end"] == pytest.approx(0.2)
    assert first["kl_med"] == pytest.approx(0.03) and first["kl_max"] == pytest.approx(0.2)
    assert first["kl_stops"] == 1  # iteration 1 only
    assert first["entropy"] == pytest.approx(-2.0) and second["entropy"] == pytest.approx(-5.0)
    assert first["mig_med"] == pytest.approx(7.5) and first["over_clip"] == 1  # 0.0 (no unroll) left out
    assert second["kl_max"] == pytest.approx(0.5) and second["kl_stops"] == 2 and second["over_clip"] == 1
    unclipped = run_curve.summarize(curve, [(0, 6)], run_curve.run_mi_clip(_write_run(tmp_path / "b")))
    assert unclipped[0]["over_clip"] is None and "| - |" in run_curve.format_table(unclipped)


def test_window_summary_averages_the_half_batch_cosine_without_dropped_unrolls():
    """cos_mean: the window's mean mi_grad_cos (mi.grad_halves), leaving out iterations whose unroll was
    dropped (they log 0, which is not a reading); '-' for a run that did not log it."""
    curve = [{"iteration": 0, "mi_grad_cos": 0.4, "mi_dropped": 0.0}, {"iteration": 1, "mi_grad_cos": 0.0, "mi_dropped": 1.0},
             {"iteration": 2, "mi_grad_cos": 0.6, "mi_dropped": 0.0}]
    (row,) = run_curve.summarize(curve, [(0, 3)], None)
    assert row["cos_mean"] == pytest.approx(0.5) and "cos_mean" in run_curve.format_table([row])
    assert run_curve.summarize([{"iteration": 0, "return": 1.0}], [(0, 1)], None)[0]["cos_mean"] is None


def test_default_windows_are_thirds_and_bad_windows_fail_in_one_line():
    assert run_curve.parse_windows(None, 300) == [(0, 100), (100, 200), (200, 300)]
    assert run_curve.parse_windows(None, 2) == [(0, 1), (1, 2)]
    assert run_curve.parse_windows("0:50,50:300", 300) == [(0, 50), (50, 300)]
    for bad in ("0-50", "5:5", "a:b"):
        with pytest.raises(run_curve.CurveError, match="--windows"):
            run_curve.parse_windows(bad, 300)


def test_cli_writes_curve_json_and_a_bad_run_exits_in_one_line(tmp_path, capsys):
    run = _write_run(tmp_path / "run")
    out = tmp_path / "curve.json"
    assert run_curve.main([str(run), "--out", str(out)]) == 0
    assert len(json.loads(out.read_text())) == 6 and "| 0-2 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match=r"^run_curve: .*missing or empty$"):
        run_curve.main([str(tmp_path / "nowhere")])


def test_a_stored_run_with_only_curve_json_prints_its_table(tmp_path, capsys):
    run = _write_run(tmp_path / "run", clip=10.0)
    stored = tmp_path / "stored"
    stored.mkdir()
    assert run_curve.main([str(run), "--out", str(stored / "curve.json")]) == 0
    (stored / "config.yaml").write_text((run / "config.yaml").read_text())
    live = run_curve.summarize(run_curve.load_curve(run)[0], [(0, 6)], 10.0)
    curve, arm, seed = run_curve.load_curve(stored)
    assert arm is None and seed is None and run_curve.summarize(curve, [(0, 6)], run_curve.run_mi_clip(stored)) == live
    capsys.readouterr()
    assert run_curve.main([str(stored), "--windows", "0:6"]) == 0
    assert "stored curve.json, 6 iterations" in capsys.readouterr().out
    with pytest.raises(run_curve.CurveError, match="leave out --arm"):
        run_curve.load_curve(stored, arm="constrained")
    (stored / "curve.json").write_text("{not json")
    with pytest.raises(SystemExit, match="not valid JSON"):
        run_curve.main([str(stored)])


def test_spearman_and_kl_spikes_rank_the_big_moves_against_the_mi_gradient(tmp_path, capsys):
    assert run_curve.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert run_curve.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert run_curve._ranks([5.0, 1.0, 5.0, 3.0]) == [3.5, 1.0, 3.5, 2.0]  # ties share their mean rank
    assert run_curve.spearman([1, 2, 3], [7, 7, 7]) is None and run_curve.spearman([1, 2], [1, 2]) is None
    # approx_kl rises with the MI-gradient norm (rho = 1) and falls with the total gradient norm (rho = -1)
    curve = [{"iteration": i, "approx_kl": 0.01 * (i % 10), "mi_grad_norm": 1.0 + i % 10, "grad_norm": 9.0 - i % 10}
             for i in range(40)] + [{"iteration": 40, "approx_kl": 5.0, "mi_grad_norm": 0.0, "grad_norm": 1.0}]
    curve[25]["approx_kl"] = 0.6  # mi_grad_norm 6: the 50th percentile (20 of the 40 unrolls below it)
    report = run_curve.kl_spikes(curve, 0.5)
    assert [s["iteration"] for s in report["spikes"]] == [25]  # iteration 40 had no unroll: left out
    assert report["spikes"][0]["mig_pct"] == pytest.approx(50.0) and report["n"] == 20
    assert report["rho_mi_grad"] > 0.9 and report["rho_grad"] < -0.9
    run = _write_run(tmp_path / "run")
    assert run_curve.main([str(run), "--spikes", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "approx_kl > 0.1: 2 iteration(s)" in out and "| 1 | 0.2 | 3 |" in out and "| 5 | 0.5 | 12 |" in out
    with pytest.raises(SystemExit, match="--spikes must be > 0"):
        run_curve.main([str(run), "--spikes", "0"])


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_privacy_frontier_measures_runs_against_the_blind_to_unconstrained_coin_flip(tmp_path, capsys):
    """benchmarks/privacy_frontier.py: the chord from the u-blind policy (0, R_b) to the unconstrained one
    (I_f, R_f) is what a private coin flip between them earns; a run's margin is its reward minus the
    chord's at its MI (clipped at the ends), and a --blind run that saw u is refused."""
    pf = _load("privacy_frontier")
    blind, free = (0.0, -30.0), (0.7, -20.0)
    assert pf.chord_margin((0.35, -25.0), blind, free) == pytest.approx(0.0)  # on the chord: a coin flip, p = 1/2
    assert pf.chord_margin((0.07, -28.0), blind, free) == pytest.approx(1.0)
    assert pf.chord_margin((-0.01, -31.0), blind, free) == pytest.approx(-1.0)  # below 0: against R_b
    assert pf.chord_margin((0.9, -21.0), blind, free) == pytest.approx(-1.0)  # past I_f: against R_f

    def run(name, reward, mi, observes_u=True):
        d = tmp_path / name
        d.mkdir()
        arm = {"reward_mean": reward, "mi_mean": mi, **({} if observes_u else {"observes_u": False})}
        (d / "results.json").write_text(json.dumps({"arms": {"a": arm}, "training": {"iterations": 300}}))
        return str(d)

    b, f, c = run("blind", -30.0, 0.0, observes_u=False), run("free", -20.0, 0.7), run("c", -28.0, 0.07)
    out = tmp_path / "frontier.json"
    assert pf.main(["--blind", b, "--free", f, "--runs", c, "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["runs"]
    assert row["chord_margin"] == pytest.approx(1.0) and row["iterations"] == 300
    assert pf.main(["--blind", f, "--free", f]) == 2  # a sighted run given as the blind reference
    assert "saw u" in capsys.readouterr().err


def test_toy_schedules_refuse_a_truncation_longer_than_the_episode_in_one_line():
    """benchmarks/toy_mi_schedules.py: --k > --horizon, an odd --episodes and an unknown schedule are
    refused before anything is compiled."""
    toy = _load("toy_mi_schedules")
    for argv, message in [(["--horizon", "4", "--k", "5"], "--k <= --horizon"),
                          (["--episodes", "7"], "even --episodes"),
                          (["--schedules", "every1,nope"], "unknown nope")]:
        with pytest.raises(SystemExit, match=message):
            toy.main(argv)


@pytest.mark.slow  # compiles two MI-PPO programs (~2 min on 2 cores)
def test_toy_schedules_report_the_training_predictors_reading_beside_the_fresh_bound(tmp_path):
    """--horizon / --k reach the env and the MI term, and each MI-on row carries the training predictor's
    reading of the evaluation episodes (the unconstrained row has none)."""
    toy = _load("toy_mi_schedules")
    out = tmp_path / "toy.json"
    assert toy.main(["--seeds", "1", "--iterations", "2", "--horizon", "6", "--k", "2", "--episodes", "8",
                     "--schedules", "unconstrained,every1", "--out", str(out)]) == 0
    rows = {r["schedule"]: r for r in json.loads(out.read_text())["rows"]}
    assert rows["every1"]["horizon"] == 6 and rows["every1"]["k"] == 2 and rows["every1"]["episodes"] == 8
    assert len(rows["every1"]["full_mi"]) == 1 and len(rows["every1"]["lam_final"]) == 1  # one seed
    assert len(rows["every1"]["full_mi_per_t"]) == 6 and len(rows["every1"]["training_predictor_mi_per_t"]) == 6
    assert rows["unconstrained"]["training_predictor_mi"] is None
    reading = rows["every1"]["training_predictor_mi"]
    assert len(reading) == 1 and abs(reading[0]) < 1.0  # a per-seed mean over t, in nats
