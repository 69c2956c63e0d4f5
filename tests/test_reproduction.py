"""`mipriv run vpn` in the paper's configuration reproduces section 5.1 (about 50 s on 2 cores, with its four audits)."""

import json
import os

import numpy as np

from tests.test_cli import mipriv
from tests.xla_flags import default_level


def test_default_vpn_run_reproduces_the_paper(tmp_path):
    run_dir = tmp_path / "vpn"
    # execution-bound: 62 s at XLA's default codegen level, 104 s at the suite's level 0
    proc = mipriv("run", "vpn", "progress=false", f"hydra.run.dir={run_dir}", env_extra=default_level(os.environ))
    assert proc.returncode == 0, proc.stderr
    arms = json.loads((run_dir / "results.json").read_text())["arms"]
    free, private = arms["lambda=0"], arms["lambda=1"]
    # unconstrained: always the IP's own mirror, T r* = 10 and I = log 4 = 1.386 (paper: 1.38)
    assert free["reward_mean"] > 9.9 and free["mi_mean"] > 1.37
    # constrained: VPN first, then one mirror: (T-1) r_VPN = 8.1 and I ~ 0 (paper: 8.10 +- 0.01, 0.0047)
    assert abs(private["reward_mean"] - 8.1) < 0.02 and private["mi_mean"] <= 0.01
    for arm in (free, private):
        for seed in arm["per_seed"]:  # every seed, exact and sampled
            assert abs(seed["reward_exact"] - seed["reward_sampled"]) < 0.05
    assert all(s["reward_exact"] > 8.05 for s in private["per_seed"])

    # and an independent audit with fresh rollouts agrees (issue: audit)
    audit = mipriv("audit", str(run_dir), "--n", "20000")
    assert audit.returncode == 0, audit.stderr
    report = json.loads((run_dir / "audit.json").read_text())
    for entry in report["arms"]["lambda=1"]:
        m = entry["mean"]
        assert abs(m["plugin_mm"] - m["exact"]) < 0.01 and m["plugin_mm"] < 0.01
        assert abs(m["adversary_accuracy"] - 0.25) < 0.03 and abs(m["base_rate"] - 0.25) < 0.03
    for entry in report["arms"]["lambda=0"]:
        m = entry["mean"]
        assert abs(m["plugin_mm"] - np.log(4)) < 0.02 and m["adversary_accuracy"] > 0.99
    for threat in ("a_1:t", "tau_a", "tau_a,tau_x"):
        other = mipriv("audit", str(run_dir), "--threat", threat, "--n", "4000")
        assert other.returncode == 0, other.stderr
        rep = json.loads((run_dir / "audit.json").read_text())
        assert rep["threat"] == threat
        # the constrained policy hides u from any view of its actions; the public VPN state does not reveal it
        assert all(e["mean"]["plugin_mm"] < 0.02 for e in rep["arms"]["lambda=1"])
