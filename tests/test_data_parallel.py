"""MI-PPO data-parallel over several devices (issue 8), on CPU with 4 fake devices: the
environments of one member split across the devices, parameters / predictor / PID replicated;
the same updates as on one device up to floating-point reduction order."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from tests.xla_flags import fake_devices

SCRIPT = textwrap.dedent('''
    import json, jax, jax.numpy as jnp, numpy as np
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.envs.robotics import EpisodeEnv
    from mipriv.runner import place_data_parallel
    from mipriv.envs.toy_turning import ToyTurning, toy_config
    from tests.helpers import toy_member

    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.num_envs": 16, "train.log_every": 2}))
    members = jax.tree.map(lambda *x: jnp.stack(x), toy_member(eps=0.0, dual_lr=0.05), toy_member(lam0=1.0))
    init, chunk = jax.jit(jax.vmap(algo.init)), jax.jit(jax.vmap(algo.run_chunk))
    out = {}
    for name, devices in (("one", None), ("four", jax.devices())):
        state = init(members)
        if devices is not None:
            state = place_data_parallel(state, algo, devices)
            shards = {len(x.sharding.device_set) for x in jax.tree.leaves(state.env_state)}
            params = {len(x.sharding.device_set) for x in jax.tree.leaves(state.policy_params)}
            out["env_devices"], out["param_devices"] = sorted(shards), sorted(params)
            out["env_shard_shape"] = list(jax.tree.leaves(state.env_state)[0].addressable_shards[0].data.shape)
        state, metrics, _ = chunk(state, members)
        out[name] = {k: np.asarray(metrics[k]).tolist() for k in ("loss_policy", "loss_critic", "mi_batch", "lam")}
        out[name + "_lam"] = np.asarray(state.lagrange.lam).tolist()
    print("RESULT" + json.dumps(out))
''')


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_mi_ppo_data_parallel_matches_one_device():
    env = fake_devices(4, os.environ)  # with the session's level-0 flags (tests/conftest.py)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, **env))
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.split("RESULT", 1)[1])
    assert out["env_devices"] == [4] and out["param_devices"] == [4]  # split, and replicated on all four
    assert out["env_shard_shape"][:2] == [2, 4]  # [members, 16 envs / 4 devices]
    for key in ("loss_policy", "loss_critic", "mi_batch", "lam"):
        a, b = out["one"][key], out["four"][key]
        for ra, rb in zip(a, b):
            for x, y in zip(ra, rb):
                assert abs(x - y) <= 1e-4 * max(1.0, abs(x)), (key, x, y)
    assert out["one_lam"] == out["four_lam"] or all(abs(x - y) < 1e-5 for x, y in zip(out["one_lam"], out["four_lam"]))
