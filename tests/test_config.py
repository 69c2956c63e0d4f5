"""Config composition and validation: Hydra rejects typos and bad types; mipriv rejects bad values."""

import pytest

from mipriv.cli import compose_config
from mipriv.config import selected_arms, validate
from mipriv.errors import UserError


def test_default_vpn_config_is_the_papers():
    cfg, run_dir, sweep_dir = compose_config("vpn", [])
    assert cfg.name == "vpn"
    assert (cfg.env.n_mirrors, cfg.env.horizon, cfg.env.r_star, cfg.env.r_minus, cfg.env.r_vpn) == (4, 10, 1.0, 0.5, 0.9)
    assert (cfg.train.epochs, cfg.train.batch_size, cfg.train.lr) == (5000, 32, 3e-3)
    arms = selected_arms(cfg)
    assert list(arms) == ["lambda=0", "lambda=1"]
    assert arms["lambda=1"]["lam"] == [1.0] * 10 and arms["lambda=1"]["eps"] is None
    assert run_dir.startswith("outputs/vpn/") and sweep_dir.startswith("outputs/sweeps/vpn/")
    validate(cfg)


def test_overrides_compose():
    cfg, run_dir, _ = compose_config(
        "vpn", ["seed=3", "train.epochs=500", "only=[constrained]", "arms.constrained.eps=[0.1]", "hydra.run.dir=/tmp/x"]
    )
    assert cfg.seed == 3 and cfg.train.epochs == 500 and run_dir == "/tmp/x"
    arms = selected_arms(cfg)
    assert list(arms) == ["lambda=1"] and arms["lambda=1"]["eps"] == [0.1] * 10


@pytest.mark.parametrize(
    "override,fragment",
    [
        ("train.epoch=5", "Key 'epoch' not in 'TrainConfig'"),
        ("train.epochs=abc", "could not be converted to Integer"),
        ("env.n_mirror=3", "Key 'n_mirror' not in 'VPNEnvConfig'"),
        ("env=nothere", "Could not find 'env/nothere'"),
        ("policy.time_input=maybe", "not a valid bool"),
    ],
)
def test_hydra_rejects_bad_overrides(override, fragment):
    with pytest.raises(UserError) as info:
        compose_config("vpn", [override])
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "override,fragment,experiment",
    [(o, f, "vpn") for o, f in [
        ("arms.constrained.eps=[-0.1]", "must be >= 0"),
        ("arms.constrained.lam=[1,2,3]", "has 3 entries"),
        ("arms.constrained.lam=[-1]", "must be >= 0"),
        ("only=[nope]", "unknown arm"),
        ("train.epochs=0", "train.epochs must be > 0"),
        ("seeds=0", "seeds must be > 0"),
        ("lagrange.mi_ema=1.5", "mi_ema"),
        ("estimator.variant=nope", "estimator.variant"),
        ("train.entropy_schedule=cosine", "entropy_schedule"),
    ]] + [(o, f, "ant") for o, f in [  # the robotics checks (validate_robotics)
        ("mi.predictor_precision=fp8", "mi.predictor_precision"),
        ("mi.every=3", "must divide"),
        ("mi.every=96", "or be a multiple of it"),
        ("mi.every=192", "must divide train.log_every=10"),
        ("mi.predictor_every=3", "mi.predictor_every=3 must divide mi.every=1"),
        ("mi.predictor_every=0", "mi.predictor_every must be > 0"),
        ("mi.k=30", "must be <= ppo.unroll_length"),
        ("env.backend=warp", "env.backend"),
    ]],
)
def test_validation_rejects_bad_values(override, fragment, experiment):
    cfg, _, _ = compose_config(experiment, [override])
    with pytest.raises(UserError) as info:
        validate(cfg)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


def test_robotics_predictor_precision_accepts_the_named_precisions():
    for name in ("default", "high", "highest"):
        validate(compose_config("ant", [f"mi.predictor_precision={name}"])[0])


def test_lagrange_lam_init_starts_a_runs_budget_arms_as_it_starts_a_sweeps_members():
    """`mipriv run EXP lagrange.lam_init=X`: budget (eps) arms left at lam 0 start at X (it used to be
    read by sweeps only, so a run ignored it silently); fixed-lambda arms and an arm's own lam are kept."""
    cfg, _, _ = compose_config("pusher", ["lagrange.lam_init=10"])
    arms = selected_arms(cfg)
    assert arms["constrained"]["lam"] == [10.0] * 100 and arms["unconstrained"]["lam"] == [0.0] * 100
    cfg, _, _ = compose_config("pusher", ["lagrange.lam_init=10", "arms.constrained.lam=[2.0]"])
    assert selected_arms(cfg)["constrained"]["lam"] == [2.0] * 100
    assert selected_arms(compose_config("pusher", [])[0])["constrained"]["lam"] == [0.0] * 100


def test_lagrange_lam_init_leaves_an_unconstrained_member_at_lambda_0():
    """eps = inf members (a sweep's unconstrained one, or the eps = inf steps of a run's arm) start at
    lambda 0 whatever lagrange.lam_init says: their lambda is never updated, so lam_init would hold
    for the whole run (session 55's eps=inf member of a lam_init=7 sweep trained at lambda 7)."""
    from mipriv.lagrange import starting_multipliers
    from mipriv.sweep import member_config

    inf = float("inf")
    assert starting_multipliers(7, [0.01, inf, 0.1]) == [7.0, 0.0, 7.0]
    cfg, _, _ = compose_config("ant", ["lagrange.lam_init=7"])
    horizon = int(cfg.env.horizon)
    assert selected_arms(member_config(cfg, "eps=inf", inf, 0))["eps=inf"]["lam"] == [0.0] * horizon
    assert selected_arms(member_config(cfg, "eps=0.01", 0.01, 0))["eps=0.01"]["lam"] == [7.0] * horizon


def test_robotics_arms_take_one_budget_and_one_multiplier_each():
    """MI-PPO reads eps[0] and lam[0] of an arm (Algorithm 4's single constraint): per-timestep values for the
    pusher or the ant are refused in one line instead of being cut to their first entry."""
    per_t = ",".join(["0.01"] * 99 + ["inf"])
    for override in (f"arms.constrained.eps=[{per_t}]", f"arms.constrained.lam=[{','.join(['1.0'] * 99 + ['2.0'])}]"):
        cfg, _, _ = compose_config("ant", [override])
        with pytest.raises(UserError, match="per-timestep values; MI-PPO"):
            validate(cfg)
    validate(compose_config("ant", [f"arms.constrained.eps=[{','.join(['0.01'] * 100)}]"])[0])  # constant: fine


def test_a_sweep_trains_its_unconstrained_member_from_lambda_0_and_says_when_a_resumed_one_started_elsewhere(
        tmp_path, monkeypatch, capsys):
    """sweep.train_sweep_members: the MemberSpecs it trains start at lagrange.starting_multipliers' lambda
    (lam_init, 0 for eps = inf); a member resumed from a checkpoint whose config.yaml says it was started
    at another lambda (an eps=inf member of a lam_init sweep begun before the fix) gets a warning."""
    from types import SimpleNamespace

    import mipriv.sweep as sweep

    cfg, _, _ = compose_config("ant", ["lagrange.lam_init=7"])
    horizon = int(cfg.env.horizon)
    taken = []

    class Stop(Exception):
        pass

    def capture(algo, cfg, specs, name):
        taken.extend(specs)
        raise Stop

    monkeypatch.setattr(sweep, "train_members", capture)
    old = tmp_path / "eps=inf_seed=0"  # begun before the fix: at lambda 7, with a checkpoint
    old.mkdir()
    (old / "config.yaml").write_text("arms:\n  eps=inf:\n    lam: [7.0]\n")
    monkeypatch.setattr(sweep, "checkpoint_iteration", lambda d: 50 if d == old else None)
    with pytest.raises(Stop):
        sweep.train_sweep_members(SimpleNamespace(NAME="ant"), cfg, SimpleNamespace(horizon=horizon), None, tmp_path,
                                  [], [(0.01, 0), (float("inf"), 0)])
    assert [(s.label, s.lam) for s in taken] == [("eps=0.01", [7.0] * horizon), ("eps=inf", [0.0] * horizon)]
    err = capsys.readouterr().err
    assert "eps=inf_seed=0: it was started at lambda 7 (its config.yaml) and resumes at lambda 0" in err
    assert "eps=0.01_seed=0: it was started" not in err


def test_robotics_prefix_preset_is_robotics_fast_with_the_whole_prefix_predictor():
    """+preset=robotics_prefix (session 53's ant recipe): robotics_fast's sizes, then the prefix predictor on
    standardised pre-tanh actions with session 51's held schedule, evaluated standardised on 4,096 episodes;
    a later override still wins, and the result validates."""
    fast, _, _ = compose_config("ant", ["+preset=robotics_fast"])
    cfg, _, _ = compose_config("ant", ["+preset=robotics_prefix", "mi.pre_tanh=false"])
    assert (cfg.ppo.num_envs, cfg.mi.rollouts, cfg.mi.d_model, cfg.mi.hold) == (
        fast.ppo.num_envs, fast.mi.rollouts, fast.mi.d_model, True)
    assert (cfg.mi.every, cfg.mi.hold_pid, cfg.mi.context, cfg.mi.standardize, cfg.mi.eval_standardize) == (
        32, True, "episode", True, True)
    assert cfg.mi.pre_tanh is False and cfg.eval.episodes == 4096 and fast.mi.context == "window"
    validate(cfg)
