"""Structured-config schemas (Hydra 1.3 / OmegaConf) and their validation.

The YAML files in ``conf/`` (shipped as package data ``mipriv.conf``) compose these
schemas; because every node is typed, a mistyped key or a value of the wrong type in an
override is rejected by Hydra itself. Checks that a type cannot express (a negative
budget, a lambda vector of the wrong length) live in :func:`validate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from mipriv.errors import UserError


# --------------------------------------------------------------------------- env group
@dataclass
class VPNEnvConfig:
    """Private internet connection (paper section 5.1, 'Internet Connectivity' table)."""

    kind: str = "vpn"
    n_mirrors: int = 4
    horizon: int = 10
    r_star: float = 1.0  # mirror matching the (private) IP address, no VPN
    r_minus: float = 0.5  # any other mirror, no VPN
    r_vpn: float = 0.9  # any mirror once the VPN is bought


@dataclass
class CustomerEnvConfig:
    """Customer service (paper appendix and its hyperparameter table)."""

    kind: str = "customer"
    horizon: int = 6
    separation: float = 2.0  # x_1 ~ N(separation * u, init_std^2)
    init_std: float = 0.5
    noise_std: float = 0.5  # dynamics noise, variance 1/4
    alpha: float = 0.0  # u also drives the dynamics (+ alpha u); the paper's variant uses 0.3


@dataclass
class ParticleEnvConfig:
    """2-D particle, u coordinate sensitive (paper 5.4 and its "2d Control" table)."""

    kind: str = "particle"
    horizon: int = 10
    noise_std: float = 0.5  # isotropic Gaussian force noise, as a velocity impulse per step
    init_std: float = 1.0  # initial positions ~ N(0, init_std^2)
    impulse: float = 1.0  # the actions' unit impulse
    dt: float = 0.5  # integration step (not given in the paper)


@dataclass
class SnapEnvConfig:
    """SNAP benefit allocation (paper appendix "SNAP Allocation" and its hyperparameter table).

    Money in dollars; the env works in units of ``income_unit`` (see mipriv/envs/snap.py).
    """

    kind: str = "snap"
    horizon: int = 4
    data_path: Optional[str] = None  # null: the committed ACS quantile summary; else a PUMS CSV (or summary .json)
    bandwidth: float = 10000.0  # KDE bandwidth of the initial incomes
    noise_std: float = 1000.0  # sigma of the yearly income change
    benefit_low: float = 1512.0  # SNAP benefit gamma ~ U(low, high) per year
    benefit_high: float = 7200.0
    poverty_line: float = 24900.0  # L in r_t = -max(0, L - x_{t+1})^2 - benefit_cost * a_t
    benefit_cost: float = 0.0  # per grant, in reward units (income_unit^2); 0 = the paper's reward
    income_unit: float = 10000.0
    obs_clip: float = 50000.0  # the policy sees clip(x - L, -obs_clip, obs_clip)


@dataclass
class RoboticsEnvConfig:
    """turning-ant / multi-pusher on Brax (paper section 5.5; mipriv/envs/robotics.py)."""

    kind: str = "ant"  # ant | pusher
    backend: str = "mjx"  # mjx | generalized | positional
    horizon: int = 100  # episode length T
    # MJX only: a fusion barrier after each quaternion product of the kinematics (identity; keeps
    # XLA:CPU from recomputing the arm's rotation chain, ~20x faster pusher steps there).
    # null: on when JAX's default backend is the CPU (mipriv/envs/mjx_compat.py)
    rotation_barrier: Optional[bool] = None
    # MJX only: Cholesky factor / solve in JAX ops instead of jaxlib's LAPACK kernels, whose batched
    # calls deadlock XLA:CPU's thread pool under jaxlib 0.10 (the ">= 512 pusher envs" stall; the default
    # cure is a sliced lowering of those calls). null: on only where that lowering could not be
    # installed (CPU, jaxlib < 0.11, other jax internals; mipriv/envs/mjx_compat.py)
    inline_cholesky: Optional[bool] = None
    # pusher only: shared (both balls i.i.d. over Brax's region) | split (ball 0 on one side of the
    # goal, ball 1 on the other: the ball the arm goes to reveals u; mipriv/envs/robotics.py)
    ball_layout: str = "shared"
    # false: the observation's u entry is always 0, so the agent is blind to u and its actions reveal
    # nothing of it (I = 0 exactly): the reference for the reward a private policy can reach
    observe_u: bool = True


# ----------------------------------------------------------------------- other groups
@dataclass
class PolicyConfig:
    """Policy and baseline networks: MLPs with the given hidden widths (tanh)."""

    hidden: List[int] = field(default_factory=lambda: [32, 32])
    critic_hidden: List[int] = field(default_factory=lambda: [32, 32])
    time_input: bool = False  # feed a one-hot of t to the policy (the critic always gets it)


@dataclass
class TrainConfig:
    epochs: int = 5000
    batch_size: int = 32
    lr: float = 3e-3
    critic_lr: float = 3e-3
    # Exploration bonus beta_i * H(q(.|s)); beta_i = entropy_coef * schedule(i).
    entropy_coef: float = 1.0
    entropy_schedule: str = "linear"  # constant | linear (to 0 at entropy_until) | inv_log
    entropy_until: float = 0.5  # fraction of training after which a linear schedule is 0
    log_every: int = 100  # iterations per compiled chunk (metrics come back per chunk)
    # wall-clock budget for training (seconds from its start, compilation included; 0 = none): when a
    # chunk ends past it, the run checkpoints, evaluates and writes its results for the iterations done
    # (results.json "training" says how many); `mipriv run --resume` / the sweep continue it
    time_limit_s: float = 0.0
    # a run directory whose checkpointed policy and value networks (its first member's) start every
    # member of this run, in place of a random init (MI-PPO; e.g. a u-blind run, env.observe_u=false,
    # which then starts acting exactly as it did: mipriv.algorithms.mi_ppo.MIPPO.warm_start)
    init_from: Optional[str] = None


@dataclass
class EstimatorConfig:
    """Model-based MI-gradient estimator (paper eq. 4, Algorithm 1)."""

    kind: str = "model_based"
    # How the sum over earlier transitions is formed (see mipriv/estimators/model_based.py):
    #   marginal  - exact expectation over a' of the ratio-weighted score (default, unbiased)
    #   resampled - ratio paired with the score of a fresh a' ~ q(.|s_t') (unbiased)
    #   paper     - ratio paired with the score of the trajectory's own a_t' (Algorithm 1
    #               read literally; biased, kept for comparison)
    #   reinforce - plain score function of all earlier actions (unbiased, no model)
    variant: str = "marginal"
    mi_baseline: bool = True  # subtract the leave-one-out batch mean of R_t (unbiased)
    # tabular discriminator: the minibatch's (a_t, u_t) frequency table, with additive
    # smoothing, and optionally leaving each trajectory's own sample out (see
    # mipriv/estimators/discriminators.py for why that matters)
    pseudocount: float = 1.0
    leave_one_out: bool = False
    # discriminator p_psi(u_t|a_t) giving R_psi (mipriv/estimators/discriminators.py):
    #   tabular      - the minibatch's (a_t, u_t) frequency table (discrete u)
    #   gaussian_mlp - a Gaussian MLP conditioned on (a_t, t), trained by maximum likelihood
    #                  alongside the policy (continuous u); p(u_t) = batch moments per t
    discriminator: str = "tabular"
    disc_hidden: List[int] = field(default_factory=lambda: [32, 32])
    disc_lr: float = 1e-2
    disc_steps: int = 1  # Adam steps on the batch's negative log-likelihood per iteration


@dataclass
class LagrangeConfig:
    """Per-timestep Lagrange multipliers (paper eq. 3)."""

    dual_lr: float = 0.05  # step size of projected dual ascent on lambda (0.5 over-shoots: eps=0 seeds then stall at 6.25)
    dual_every: int = 1  # iterations between dual steps
    # initial lambda of budget (eps) arms: every member of a sweep, and each budget arm of a run whose
    # arms.NAME.lam is left at 0 (an arm's own non-zero lam wins); eps = inf members and steps start at 0
    # (lagrange.starting_multipliers: nothing would ever move an unconstrained member's lambda)
    lam_init: float = 0.0
    lam_max: float = 100.0  # cap for dual ascent
    # estimate of I(a_t;u_t) the dual step compares to eps: plug-in on the batch,
    # with the Miller-Madow bias correction (plugin_mm) or without (plugin); with the
    # gaussian_mlp discriminator (continuous u) always its batch mean of R_psi per t
    mi_estimate: str = "plugin_mm"
    mi_ema: float = 0.9  # exponential smoothing of that estimate across iterations


@dataclass
class ArmConfig:
    """One trained policy: fixed multipliers, or a budget eps_t with dual ascent."""

    label: str = ""  # name in results.json; defaults to the arm's key
    lam: List[float] = field(default_factory=lambda: [0.0])  # one value, or one per timestep
    eps: Optional[List[float]] = None  # budget: one value, or one per timestep


@dataclass
class EvalConfig:
    episodes: int = 16384  # Monte-Carlo episodes per policy for the sampled figures
    log_episodes: int = 16  # episodes per policy written to trajectories.mcap / recording.rrd
    # robotics (MI-PPO) only: run the evaluation episodes in slices of this many envs, one member at a
    # time (bounds memory); null = one program, except 256 where jaxlib 0.10's LAPACK kernels can still
    # deadlock on a CPU (neither cure of mipriv/envs/mjx_compat.py in place; README); 0 = never
    chunk: Optional[int] = None


@dataclass
class DPQLConfig:
    """Differentially-private Q-learning baseline (mipriv/algorithms/dpql.py)."""

    sigmas: List[float] = field(default_factory=lambda: [0.1, 5.0])  # functional-noise scales (the DP knob)
    episodes: int = 1500
    hidden: List[int] = field(default_factory=lambda: [32, 32])
    lr: float = 1e-3
    gamma: float = 0.9
    # bootstrap through the episode's end (a time limit, as the states carry no time) instead
    # of treating it as terminal
    truncate: bool = False
    batch_size: int = 32
    buffer_size: int = 10000
    target_every: int = 100  # environment steps between target-network copies
    huber_delta: float = 1.0
    grad_clip: float = 1.0
    noise_capacity: int = 32  # points one episode's GP path can remember
    eval_epsilon: float = 0.0  # exploration rate of the evaluated policy (the noise stays on)
    eval_paths: int = 2000  # GP paths averaged in the exact evaluation


@dataclass
class MIRLConfig:
    """MIRL soft Q-learning baseline (mipriv/algorithms/mirl.py)."""

    betas: List[float] = field(default_factory=lambda: [0.1])
    beta_schedule: str = "constant"  # constant (paper 5.3) | linear (the original, beta -> beta_final)
    beta_final: float = 100.0
    episodes: int = 3000
    gamma: float = 0.9
    lr: float = 1.0
    lr_exponent: float = 0.8  # alpha = lr / n(s,a)^exponent
    prior_lr: float = 0.002


@dataclass
class ModelFreeConfig:
    """Model-free arms (paper Algorithm 2): I(tau_a, tau_x; tau_u) <= eps with a learned predictor.

    Used by ``customer``: trained after the model-based arms, on the env with ``env.alpha``
    replaced by ``alpha`` (the paper's non-u-shielded variant), into RUN/model_free/.
    """

    enabled: bool = False
    alpha: float = 0.3  # env.alpha of these arms
    arms: Dict[str, ArmConfig] = field(default_factory=dict)  # lam / eps: ONE value (one constraint per trajectory)
    predictor_hidden: List[int] = field(default_factory=lambda: [64, 64])
    predictor_lr: float = 1e-3
    predictor_steps: int = 1  # n of Algorithm 2: predictor steps (fresh batches) per policy step
    pseudocount: float = 1.0  # additive smoothing of the batch marginal p(u)
    audit_steps: int = 600  # Adam steps of the fresh held-out predictor that evaluates each policy


@dataclass
class LauncherConfig:
    """Where ``mipriv sweep`` trains its members (mipriv/launchers.py; conf/launcher/*.yaml).

    inline: all members in this process, as one vmapped program (over all local devices).
    submitit_local / submitit_slurm: one job per ``members_per_job`` members through submitit
    (local processes, or SLURM jobs; preempted jobs requeue and resume from checkpoints).
    """

    kind: str = "inline"  # inline | submitit_local | submitit_slurm
    members_per_job: int = 1
    folder: Optional[str] = None  # submitit's logs and pickles; default SWEEP_DIR/.submitit
    timeout_min: int = 60
    cpus_per_task: int = 2
    gpus_per_node: int = 0
    mem_gb: float = 8.0
    partition: Optional[str] = None  # SLURM only
    account: Optional[str] = None
    qos: Optional[str] = None
    additional: Dict[str, str] = field(default_factory=dict)  # extra sbatch options, e.g. {constraint: a100}
    max_parallel: int = 64  # SLURM array parallelism


@dataclass
class PPOConfig:
    """PPO of the robotics experiments (mipriv/algorithms/mi_ppo.py; paper's PPO table, Brax defaults
    elsewhere). One iteration = num_envs x unroll_length steps, then update_epochs passes over
    num_minibatches minibatches (of whole env rows); the learning rate is train.lr."""

    num_envs: int = 2048
    unroll_length: int = 20  # must be >= mi.k (the predictor trains on windows of the unrolls)
    num_minibatches: int = 16
    update_epochs: int = 4
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_eps: float = 0.3
    entropy_cost: float = 1.0e-2
    value_cost: float = 0.5
    reward_scaling: float = 5.0
    max_grad_norm: float = 10.0
    weight_decay: float = 1.0e-6
    normalize_obs: bool = True
    # early stop of an iteration's gradient steps once a minibatch's approximate KL from the
    # behaviour policy exceeds 1.5 x this (Stable-Baselines3's target_kl); null = off (Brax's PPO)
    target_kl: Optional[float] = None
    # results.json "final_update" warns when the last iteration's approx_kl exceeds this (nats; null =
    # never): the update that ends training can collapse the policy that is then evaluated (RESULTS.md,
    # session 31: approx_kl 24.9, evaluated reward -39.6 against a training return of -23)
    final_kl_warn: Optional[float] = 1.0
    # learning-rate schedule: null = constant train.lr (Brax's PPO); a number = linear from train.lr at
    # the first gradient step to this at the last of train.epochs iterations (PureJaxRL's anneal_lr
    # with 0); steps that ppo.target_kl or a non-finite gradient leave out do not advance it. On the
    # split pusher 3e-4 -> 3e-5 trained more smoothly but ended at a higher MI (RESULTS.md, session 25)
    lr_final: Optional[float] = None
    hidden: List[int] = field(default_factory=lambda: [32, 32, 32, 32])  # swish (Brax default)
    critic_hidden: List[int] = field(default_factory=lambda: [256, 256, 256, 256, 256])


@dataclass
class ReparamMIConfig:
    """Reparameterised truncated MI term (Algorithm 3) and PID Lagrangian (Algorithm 4)."""

    enabled: bool = True  # false: plain PPO (no predictor, no k-step unrolls)
    k: int = 10  # truncation horizon of the differentiable unrolls and predictor windows
    # truncated rollouts r per gradient step (per unroll). The likelihood score's gradient carries the sampled
    # u's noise, which r averages: on the ant (+preset=robotics_fast's 1024, eps 0.001, lambda ~6-10) 4x (4096)
    # took the MI-noise control's cost away (u-blind, MI term on: 172.8 against 144.9 at 1024 and the blind
    # policy's 172.4, seeds 0-1) and raised the kl recipe's reward 26 (seed 0, 108.8 -> 134.6), but that policy
    # then leaked past its training predictor (full MI 0.059 against 0.012 on 4,096 episodes, 0.024 on 8,192; seed 1
    # 0.021), which read ~0.
    # Cost: +16% training time and +40 s compile side by side on an H200 (RESULTS.md, session 59)
    rollouts: int = 128
    windows: int = 256  # (a_{t-k:t}, u) windows per gradient step for the predictor's likelihood
    # the k-step unrolls (and PID update) on every n-th gradient step only (1 = Algorithm 3); n divides
    # the gradient steps per iteration (ppo.update_epochs x ppo.num_minibatches) or is a multiple of
    # them: one unroll per n / steps iterations (which must divide train.log_every)
    every: int = 1
    hold: bool = False  # with every > 1: apply each unroll's MI gradient on the steps until the next one too
    # with hold: also run the PID update (Algorithm 4) after each held step, with the held unroll's I, as
    # Algorithm 4 steps after every gradient step; without it the integral gains 1/every as fast per step
    hold_pid: bool = False
    # the predictor's likelihood step on every n-th gradient step only (n divides mi.every), each on
    # n x mi.windows windows of the iteration's whole batch (1 = every step, Algorithm 3); between
    # them its gradient is zero, but AdamW's momentum still moves it. For GPUs (small steps are
    # latency-bound); on a CPU the larger batch is slower (benchmarks/bench_predictor_batching.py)
    predictor_every: int = 1
    remat: bool = False  # recompute each simulated step in the reverse pass (less memory, ~1 more forward step)
    d_model: int = 256  # predictor (paper: 6 layers, embedding 256, 4 heads)
    num_heads: int = 4
    num_layers: int = 6
    dropout: float = 0.1  # predictor dropout while it trains by maximum likelihood (paper; off in the MI term)
    # the training predictor's matmul precision (default / high / highest; null: jax's default, which
    # benchmarks/gpu/call.sh sets to highest for the simulator's sake): 'default' lets a GPU run the
    # predictor's likelihood and scoring in TF32, the MI term's largest cost at the paper's size
    predictor_precision: Optional[str] = None
    # clip d I / d phi to this global norm before it is scaled by lambda (and held, mi.hold), apart
    # from PPO's ppo.max_grad_norm on the summed gradient; null = no own clip (the paper). Built after
    # the k = 20 pusher's collapse, where the MI gradient's norm ran 8.6 -> 7,930 -> 5.9e7 as it
    # happened (RESULTS.md, session 26); whether that gradient set the collapse off is not known
    max_grad_norm: Optional[float] = None
    # the predictor's AdamW step size; null = train.lr (the paper: "the same learning rate could be used
    # for the policy and the predictor"). Applied as predictor_lr / train.lr times the predictor's AdamW
    # update (as its own AdamW at that rate would step, weight decay included; the optimizer state is
    # unchanged), so ppo.lr_final's anneal scales it by the same factor. Built when the split pusher at
    # eps 0.001 fooled its training predictor (it read 0.023 nats where a fine-tuned one read 0.135,
    # RESULTS.md session 29): a faster adversary for short runs
    predictor_lr: Optional[float] = None
    # what the training predictor reads: 'window' = the k actions a_{t-k:t} (Algorithm 3, the paper);
    # 'episode' = the episode's whole action prefix a_{1:t}, the k unrolled actions after the start
    # state's recorded ones (the gradient still flows through the k unrolled steps only). Built because
    # k = 10 windows of the split pusher told u ~0.09 nats where the whole history told ~0.6 (RESULTS.md,
    # session 26): the window bound is not the full-trajectory MI the evaluation measures
    context: str = "window"
    # the TRAINING predictor (its likelihood steps, the MI term's unrolls, hence the constraint) reads each
    # a_t standardised per timestep and dimension, (a - mean_t) / sqrt(var_t + 1e-4^2), with running
    # statistics of the training batches (updated once per iteration before its gradient steps, an
    # exponential average of momentum mi.standardize_momentum; the first batch's exactly at the timesteps
    # it visits). The same MI (an invertible map of each a_t), but the predictor can resolve u-dependent
    # differences far below the actions' scale (both predictors missed the toy's saturated leak on raw
    # actions, RESULTS.md, session 52); the MI gradient is still damped by tanh's slope (mi.pre_tanh
    # removes that). Not the paper's (false = Algorithm 3's raw actions); mi.eval_standardize is the
    # evaluation's own switch
    standardize: bool = False
    standardize_momentum: float = 0.9
    # the training predictor reads the pre-tanh actions atanh(a) (before mi.standardize, whose statistics
    # are then theirs): the same MI (tanh is invertible), but the MI term's gradient reaches the policy's
    # Gaussian undamped (d atanh(tanh(x)) / dx = 1) where tanh is flat: with mi.standardize alone the toy's
    # training predictor read the leak (0.57-0.69 nats, lambda 34-59) while the policy, at tanh slope
    # 0.008-0.024, could not move it (RESULTS.md, session 53). Not the paper's
    pre_tanh: bool = False
    # false: the MI term's gradient is taken through the policy's Gaussian mean only (in the unrolls'
    # reparameterised actions the scale is that of the stop-gradiented parameters, held constant in phi), so
    # that the constraint is met by actions that do not depend on u rather than by noisier ones. The scale's
    # own output weights then get PPO's gradient alone; the hidden layers that the mean and the scale share
    # still move it. mi_grad_norm (and mi_grad_norm_k*, the held gradient) measure this restricted
    # gradient, so they do not compare across the two settings. On the ant 25 of 26 runs at lambda
    # >= 5 ended with the policy's entropy at -2.0 to -5.0 (lambda < 2, blind included: -5.7 to -7.2), and
    # reward falls as entropy rises (correlation -0.79 over 37 runs). On the toy, false kept the entropy
    # low but the warm-started recipe then leaked (full MI 0.30 against -0.02): the noise is how the budget
    # is met there, and false is no fix (RESULTS.md, session 56). Not the paper's (true = Algorithm 3)
    scale_grad: bool = True
    # diagnostic: each unroll's r rollouts as two independent halves of r / 2 (needs an even mi.rollouts).
    # The MI term's value and gradient are the halves' means, which is the same estimator as one unroll of r
    # up to the halves' unmasked-position counts (but other random draws: a run with it is not seed-for-seed
    # one without); the cosine between the two halves' d I / d phi is logged as mi_grad_cos, the gradient's
    # signal against its sampling noise: about 0 where the gradient is all noise, near 1 where the r / 2
    # rollouts agree. For signal g and per-rollout noise of total variance s2, E cos ~ |g|^2 / (|g|^2 + 2 s2 / r):
    # the cosine is of r / 2-rollout gradients, and the applied mean of r has twice their |g|^2 / variance.
    # The MI-noise control (env.observe_u=false, MI 0 by construction, which still cost the ant 34 reward,
    # RESULTS.md, session 57) reads ~0 only once its predictor is near uniform: for a predictor that is not,
    # the expected gradient is that of -KL(p(u) || p_psi(.|a)), not 0 (the toy's warm-started control: 0.007,
    # its recipe 0.27). Not the paper's (false = Algorithm 3)
    grad_halves: bool = False
    # mi.context=episode: episode prefixes per gradient step for the predictor's likelihood, drawn
    # among the minibatch's 2n (n envs' current and new episodes) that hold a step to train on; null:
    # all 2n. Each is trained on at all its recorded steps; on the split pusher 32 x T = 100 positions
    # (~1.5x the flops of mi.windows' 256 x k = 10) hold ~1,600 of them, the windows 2,560 (all 2n:
    # ~12x the flops, ~3.4x a pusher iteration on a 2-core CPU; benchmarks/RESULTS.md, session 34)
    sequences: Optional[int] = 32
    # the MI term's per-step score (the policy's gradient and the constraint's reading): 'likelihood' =
    # log p_psi(u | a) - log p(u) at the true u (Algorithm 3, the paper); 'posterior_kl' = KL(p_psi(. | a)
    # || p(u)), the predictor's divergence from the prior whatever u is. Both have mean I(a; u) when
    # p_psi is the posterior; against a lagging predictor the likelihood score goes below 0 for a policy
    # that flips what psi learnt (still revealing u), the KL score cannot. The price: with psi held at
    # the posterior only the likelihood score's gradient is dI/dphi; the KL score's points the same way
    # but is far weaker near I = 0 (13x on a Gaussian toy, tests/test_predictor.py), so lambda has to
    # grow. Built when the split pusher's training predictor read -0.32 nats of evaluation episodes a
    # fresh predictor read 0.39 from (RESULTS.md, session 35). On the ant (session 58, one seed, eps
    # 0.001): the KL score did not read the sampled u, so a u-blind policy trained with it lost nothing
    # to the MI term (168.3 against the blind 168.5; the likelihood score cost it 18), but where u was
    # to hide it leaked (full MI 0.063) as lambda ran to 28 and the policy's entropy rose 6 nats: R 47
    term: str = "likelihood"
    # T > 1: the MI term's gradient through the predictor's log-probabilities tempered by T, times T
    # (log_softmax(log p_psi / T)); its value, which the PID reads, is unchanged. Per position and logit
    # onehot(u) - p_T instead of onehot(u) - p: about equal near p = 1/2, not vanishing as a confident
    # predictor's p -> 1 (for binary u each position keeps its sign, reweighted). mi.term=likelihood
    # only. mi_grad_norm then reports the tempered gradient's norm; the grad-norm diagnostic
    # (mi.grad_norm_ks) stays Algorithm 3's. Not the paper's (1 = Algorithm 3). Toy evidence only, 8 seeds
    # (RESULTS.md, session 40): with mi.predictor_every=8 one seed that lambda 16 left revealing u hid it
    # at T = 4 with lambda 1.8 (mean full MI 0.19 -> 0.11); without predictor_every the MI did not change
    grad_temperature: float = 1.0
    kp: float = 1.0
    ki: float = 0.1
    kd: float = 0.001
    grad_norm_ks: List[int] = field(default_factory=list)  # diagnostic: MI-gradient norm for these k each iteration
    # evaluation: a FRESH predictor of u from a_{1:t} on held-out rollouts of the final policy
    eval_steps: int = 1000
    eval_d_model: int = 64
    eval_layers: int = 2
    # the fresh predictor's Adam step size. On the ant's 4x-rollout kl policy (session 59, 8,192 CPU episodes) 1e-3
    # never beat the uniform prior on validation (MI NOT MEASURED) where 3e-4 read 0.100 nats (best step 172 of
    # 1,000); its 4,096-episode fit at 1e-3 read 0.063 from step 57. One policy: a lower rate may read more on others
    eval_lr: float = 1.0e-3
    eval_validation: float = 0.25  # of the fitting half, held out for early stopping (0 = none)
    # the fresh predictor reads each a_t standardised per timestep and dimension (the fitting half's mean
    # and std): the same MI, but u-dependent differences far below the actions' scale become visible (on the
    # toy turning task a policy at tanh saturation read 0.000 raw and 0.643 standardised, at the toy's 200
    # steps; RESULTS.md, session 52). Off by default so that earlier readings stay comparable
    eval_standardize: bool = False
    # the results table warns where fewer evaluation episodes (eval.episodes) measured the full MI: on the
    # split pusher 512 read 0.000 nats where 2,048 read 0.479 of one policy (RESULTS.md, session 49)
    eval_min_episodes: int = 2048


@dataclass
class DebugConfig:
    """Fault injection for the tests of the failure path."""

    nan_at_iteration: int = -1  # >= 0: the policy loss becomes NaN at this iteration
    nan_mi_at_iteration: int = -1  # >= 0 (MI-PPO): the MI term's value and gradient are NaN at this iteration


@dataclass
class Config:
    name: str = MISSING  # experiment name (set by conf/experiment/*.yaml)
    seed: int = 0
    seeds: int = 1  # seeds per arm (seed, seed+1, ...), trained together under vmap
    env: Any = MISSING
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    lagrange: LagrangeConfig = field(default_factory=LagrangeConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    arms: Dict[str, ArmConfig] = field(default_factory=dict)
    only: List[str] = field(default_factory=list)  # train only these arms (keys); [] = all
    progress: bool = True  # periodic progress line on stderr
    checkpoint_every: int = 500  # iterations between full-state checkpoints (rounded up to train.log_every)
    # false (MI-PPO): checkpoints leave out the environments' states (with MJX, ~12-16 kB per env,
    # twice: hundreds of MB for a GPU sweep); a resumed run restarts its environments from reset
    checkpoint_env: bool = True
    # at every checkpoint also keep each member's policy / critic parameters and lambda in
    # RUN/snapshots/params-ITERATION.npz (parameters only: kB to a few MB each, all kept) so that an
    # earlier policy can be evaluated (`mipriv evaluate RUN --at ITERATION`); false = none
    snapshot_policies: bool = True
    devices: int = 0  # local devices (GPUs) to use: 0 = all, 1 = the first only
    # how several devices share the work: members (each device trains some members) or data
    # (every member's environments are split across the devices; MI-PPO)
    parallel: str = "members"
    launcher: LauncherConfig = field(default_factory=LauncherConfig)
    debug: DebugConfig = field(default_factory=DebugConfig)
    dpql: DPQLConfig = field(default_factory=DPQLConfig)
    mirl: MIRLConfig = field(default_factory=MIRLConfig)
    model_free: ModelFreeConfig = field(default_factory=ModelFreeConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    mi: ReparamMIConfig = field(default_factory=ReparamMIConfig)


ENV_SCHEMAS = {"vpn": VPNEnvConfig, "customer": CustomerEnvConfig, "particle": ParticleEnvConfig,
               "snap": SnapEnvConfig, "ant": RoboticsEnvConfig, "pusher": RoboticsEnvConfig}


def typed_config(plain):
    """A saved (resolved) config re-typed by the schemas, e.g. a run's config.yaml for --resume."""
    from omegaconf import OmegaConf

    kind = OmegaConf.select(plain, "env.kind")
    if kind not in ENV_SCHEMAS:
        raise UserError(f"config has unknown env.kind {kind!r}")
    try:
        return OmegaConf.merge(OmegaConf.structured(Config(env=ENV_SCHEMAS[kind]())), plain)
    except Exception as e:
        raise UserError(f"saved config does not match this version's schema: {str(e).splitlines()[0]}") from None


def settings_added(plain, typed) -> list:
    """``key=value`` for each setting of ``typed`` (:func:`typed_config` of ``plain``) that the saved
    ``plain`` lacks: options added since the run was written, which take this version's defaults."""
    from omegaconf import OmegaConf

    def leaves(node, prefix=""):
        for key, value in node.items():
            path = f"{prefix}{key}"
            if isinstance(value, dict):
                yield from leaves(value, path + ".")
            else:
                yield path, value

    missing = object()
    return [f"{path}={value}" for path, value in leaves(OmegaConf.to_container(typed, resolve=False))
            if OmegaConf.select(plain, path, default=missing) is missing]


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="env", name="vpn_schema", node=VPNEnvConfig)
    cs.store(group="env", name="customer_schema", node=CustomerEnvConfig)
    cs.store(group="env", name="particle_schema", node=ParticleEnvConfig)
    cs.store(group="env", name="snap_schema", node=SnapEnvConfig)
    cs.store(group="env", name="robotics_schema", node=RoboticsEnvConfig)


# ------------------------------------------------------------------------ validation
_ENTROPY_SCHEDULES = ("constant", "linear", "inv_log")
_VARIANTS = ("marginal", "resampled", "paper", "reinforce")
_MI_ESTIMATES = ("plugin", "plugin_mm")
_LAUNCHERS = ("inline", "submitit_local", "submitit_slurm")
_DISCRIMINATORS = ("tabular", "gaussian_mlp")


def _vector(values, horizon: int, what: str) -> List[float]:
    values = [float(v) for v in values]
    if len(values) not in (1, horizon):
        raise UserError(
            f"{what} has {len(values)} entries; give one value or one per timestep (T={horizon})"
        )
    if any(v < 0 for v in values):
        raise UserError(f"{what} must be >= 0, got {values}")
    return values * horizon if len(values) == 1 else values


def selected_arms(cfg) -> Dict[str, dict]:
    """The arms to train, as plain dicts with full-length ``lam`` and ``eps`` vectors."""
    from mipriv.lagrange import starting_multipliers  # (jax: not at import, the CLI's help stays quick)

    horizon = int(cfg.env.horizon)
    unknown = [a for a in cfg.only if a not in cfg.arms]
    if unknown:
        raise UserError(f"only={list(cfg.only)}: unknown arm(s) {unknown}; arms are {list(cfg.arms)}")
    keys = list(cfg.only) if cfg.only else list(cfg.arms)
    if not keys:
        raise UserError("no arms to train (arms is empty)")
    arms = {}
    for key in keys:
        arm = cfg.arms[key]
        label = arm.label or key
        lam = _vector(arm.lam, horizon, f"arms.{key}.lam")
        eps = None if arm.eps is None else _vector(arm.eps, horizon, f"arms.{key}.eps")
        if eps is not None and not any(lam) and cfg.lagrange.lam_init:  # as a sweep's members start
            lam = starting_multipliers(cfg.lagrange.lam_init, eps)
        arms[label] = {"key": key, "lam": lam, "eps": eps}
    return arms


def validate(cfg) -> None:
    """Raise UserError (one line) for values the schema types cannot rule out."""
    t = cfg.train
    positive = {
        "train.epochs": t.epochs,
        "train.batch_size": t.batch_size,
        "train.log_every": t.log_every,
        "seeds": cfg.seeds,
        "eval.episodes": cfg.eval.episodes,
        "env.horizon": cfg.env.horizon,
        "lagrange.dual_every": cfg.lagrange.dual_every,
        "checkpoint_every": cfg.checkpoint_every,
    }
    for key, value in positive.items():
        if value <= 0:
            raise UserError(f"{key} must be > 0, got {value}")
    if not t.time_limit_s >= 0:
        raise UserError(f"train.time_limit_s must be >= 0 (0 = no limit), got {t.time_limit_s}")
    for key, value in {"train.lr": t.lr, "train.critic_lr": t.critic_lr}.items():
        if not value > 0:
            raise UserError(f"{key} must be > 0, got {value}")
    nonneg = {
        "train.entropy_coef": t.entropy_coef,
        "lagrange.dual_lr": cfg.lagrange.dual_lr,
        "lagrange.lam_init": cfg.lagrange.lam_init,
        "estimator.pseudocount": cfg.estimator.pseudocount,
        "eval.log_episodes": cfg.eval.log_episodes,
        "seed": cfg.seed,
    }
    for key, value in nonneg.items():
        if value < 0:
            raise UserError(f"{key} must be >= 0, got {value}")
    if not 0.0 <= cfg.lagrange.mi_ema < 1.0:
        raise UserError(f"lagrange.mi_ema must be in [0, 1), got {cfg.lagrange.mi_ema}")
    if t.entropy_schedule not in _ENTROPY_SCHEDULES:
        raise UserError(f"train.entropy_schedule must be one of {_ENTROPY_SCHEDULES}, got {t.entropy_schedule!r}")
    if cfg.estimator.variant not in _VARIANTS:
        raise UserError(f"estimator.variant must be one of {_VARIANTS}, got {cfg.estimator.variant!r}")
    if cfg.lagrange.mi_estimate not in _MI_ESTIMATES:
        raise UserError(f"lagrange.mi_estimate must be one of {_MI_ESTIMATES}, got {cfg.lagrange.mi_estimate!r}")
    if cfg.estimator.discriminator not in _DISCRIMINATORS:
        raise UserError(f"estimator.discriminator must be one of {_DISCRIMINATORS}, got {cfg.estimator.discriminator!r}")
    if cfg.estimator.disc_steps < 1 or not cfg.estimator.disc_lr > 0:
        raise UserError("estimator.disc_steps must be >= 1 and estimator.disc_lr > 0")
    if any(h <= 0 for h in list(cfg.policy.hidden) + list(cfg.policy.critic_hidden) + list(cfg.estimator.disc_hidden)):
        raise UserError("policy.hidden / policy.critic_hidden / estimator.disc_hidden widths must be > 0")
    if cfg.estimator.leave_one_out and cfg.estimator.pseudocount <= 0:
        raise UserError("estimator.leave_one_out needs estimator.pseudocount > 0")
    if cfg.env.kind in ("ant", "pusher"):
        validate_robotics(cfg)
    selected_arms(cfg)
    if cfg.parallel not in ("members", "data"):
        raise UserError(f"parallel must be 'members' or 'data', got {cfg.parallel!r}")
    if cfg.launcher.kind not in _LAUNCHERS:
        raise UserError(f"launcher.kind must be one of {_LAUNCHERS}, got {cfg.launcher.kind!r}")
    if cfg.launcher.members_per_job < 1 or cfg.launcher.timeout_min < 1:
        raise UserError("launcher.members_per_job and launcher.timeout_min must be >= 1")
    if cfg.model_free.enabled:
        model_free_arms(cfg)
        mf = cfg.model_free
        if mf.predictor_steps < 1 or not mf.predictor_lr > 0 or mf.pseudocount <= 0 or mf.audit_steps < 1:
            raise UserError("model_free.predictor_steps, predictor_lr, pseudocount and audit_steps must be > 0")


def model_free_arms(cfg) -> Dict[str, dict]:
    """The model-free arms as plain dicts with one-entry ``lam`` / ``eps`` (a trajectory constraint)."""
    arms = {}
    for key, arm in cfg.model_free.arms.items():
        label = arm.label or key
        lam = _vector(arm.lam, 1, f"model_free.arms.{key}.lam")
        eps = None if arm.eps is None else _vector(arm.eps, 1, f"model_free.arms.{key}.eps")
        arms[label] = {"key": key, "lam": lam, "eps": eps}
    if not arms:
        raise UserError("model_free.enabled=true but model_free.arms is empty")
    return arms


def check_grad_halves(m) -> None:
    """``mi.grad_halves`` (config ``mi``) splits each unroll's rollouts in two: UserError (one line) for an
    odd ``mi.rollouts`` with the MI term on. Called by :func:`validate_robotics` and by MIPPO itself (built
    directly, as the toy benchmarks do, it is not validated)."""
    if m.enabled and m.grad_halves and int(m.rollouts) % 2:
        raise UserError(f"mi.grad_halves=true splits each unroll's rollouts in two halves: mi.rollouts must be even, got {m.rollouts}")


def validate_robotics(cfg) -> None:
    p, m = cfg.ppo, cfg.mi
    for key, arm in cfg.arms.items():  # MI-PPO holds one budget and one multiplier per arm (Algorithm 4)
        for name in ("eps", "lam"):
            values = getattr(arm, name)
            if values is not None and len({float(v) for v in values}) > 1:
                raise UserError(f"arms.{key}.{name} has per-timestep values; MI-PPO (pusher, ant) takes one "
                                f"{name} per arm (Algorithm 4's single constraint): give a single value")
    if cfg.env.backend not in ("mjx", "generalized", "positional"):
        raise UserError(f"env.backend must be one of ('mjx', 'generalized', 'positional'), got {cfg.env.backend!r}")
    if cfg.env.ball_layout not in ("shared", "split") or (cfg.env.kind != "pusher" and cfg.env.ball_layout != "shared"):
        raise UserError(f"env.ball_layout must be 'shared' or 'split' (the multi-pusher only), got {cfg.env.ball_layout!r}"
                        f" for env.kind={cfg.env.kind!r}")
    for key, value in {"ppo.num_envs": p.num_envs, "ppo.unroll_length": p.unroll_length,
                       "ppo.num_minibatches": p.num_minibatches, "ppo.update_epochs": p.update_epochs,
                       "mi.k": m.k, "mi.rollouts": m.rollouts, "mi.every": m.every, "mi.predictor_every": m.predictor_every, "mi.windows": m.windows, "mi.eval_steps": m.eval_steps,
                       "mi.num_layers": m.num_layers, "mi.eval_layers": m.eval_layers}.items():
        if value <= 0:
            raise UserError(f"{key} must be > 0, got {value}")
    if p.num_envs % p.num_minibatches:
        raise UserError(f"ppo.num_envs={p.num_envs} must be a multiple of ppo.num_minibatches={p.num_minibatches}")
    if m.enabled and m.k > p.unroll_length:
        raise UserError(f"mi.k={m.k} must be <= ppo.unroll_length={p.unroll_length} (predictor windows come from the unrolls)")
    n_steps = p.update_epochs * p.num_minibatches
    if m.every <= n_steps and n_steps % m.every or m.every > n_steps and m.every % n_steps:
        raise UserError(f"mi.every={m.every} must divide ppo.update_epochs x ppo.num_minibatches = {n_steps} "
                        f"(gradient steps per iteration) or be a multiple of it (one unroll per so many iterations)")
    if m.enabled and m.every > n_steps and cfg.train.log_every % (m.every // n_steps):
        raise UserError(f"mi.every={m.every} unrolls once per {m.every // n_steps} iterations, which must divide "
                        f"train.log_every={cfg.train.log_every} (iterations per compiled chunk)")
    if m.hold_pid and not (m.hold and m.every > 1):
        raise UserError(f"mi.hold_pid=true needs mi.hold=true and mi.every > 1 (it runs the PID on the held steps), "
                        f"got mi.hold={m.hold}, mi.every={m.every}")
    if min(m.every, n_steps) % m.predictor_every:
        raise UserError(f"mi.predictor_every={m.predictor_every} must divide mi.every={m.every} and the {n_steps} "
                        "gradient steps per iteration (the predictor steps on the unrolls' gradient steps and on "
                        "every n-th step between them)")
    if cfg.eval.chunk is not None and cfg.eval.chunk < 0:
        raise UserError(f"eval.chunk must be >= 0 (0 = no slicing) or null (256 on CPU), got {cfg.eval.chunk}")
    if m.d_model % m.num_heads or m.eval_d_model % m.num_heads:
        raise UserError(f"mi.d_model / mi.eval_d_model must be multiples of mi.num_heads={m.num_heads}")
    if not 0.0 <= m.eval_validation < 1.0:
        raise UserError(f"mi.eval_validation must be in [0, 1), got {m.eval_validation}")
    if m.eval_min_episodes < 0:
        raise UserError(f"mi.eval_min_episodes must be >= 0 (0 = never warn), got {m.eval_min_episodes}")
    if not 0.0 <= m.dropout < 1.0:
        raise UserError(f"mi.dropout must be in [0, 1), got {m.dropout}")
    from mipriv.estimators.predictor import matmul_precision  # the predictor's own check (imports jax)

    matmul_precision(m.predictor_precision, "mi.predictor_precision")
    if m.max_grad_norm is not None and not m.max_grad_norm > 0:
        raise UserError(f"mi.max_grad_norm must be > 0 or null (no clip of its own), got {m.max_grad_norm}")
    if m.predictor_lr is not None and not m.predictor_lr > 0:
        raise UserError(f"mi.predictor_lr must be > 0 or null (train.lr, the paper), got {m.predictor_lr}")
    if any(k <= 0 for k in m.grad_norm_ks):
        raise UserError(f"mi.grad_norm_ks must be > 0, got {list(m.grad_norm_ks)}")
    if not (m.grad_temperature > 0 and math.isfinite(m.grad_temperature)):
        raise UserError(f"mi.grad_temperature must be finite and > 0 (1 = Algorithm 3's gradient), got {m.grad_temperature}")
    check_grad_halves(m)
    if not 0.0 <= m.standardize_momentum < 1.0:
        raise UserError(f"mi.standardize_momentum must be in [0, 1) (0: each iteration's batch alone), got {m.standardize_momentum}")
    if m.grad_temperature != 1 and m.term != "likelihood":
        raise UserError("mi.grad_temperature != 1 needs mi.term=likelihood (the tempered KL score's gradient is ~T "
                        "times weaker near p = 1/2, not un-saturated)")
    if m.term not in ("likelihood", "posterior_kl"):
        raise UserError(f"mi.term must be 'likelihood' (Algorithm 3) or 'posterior_kl', got {m.term!r}")
    if m.context not in ("window", "episode"):
        raise UserError(f"mi.context must be 'window' (Algorithm 3) or 'episode', got {m.context!r}")
    if m.sequences is not None and not m.sequences >= 1:
        raise UserError(f"mi.sequences must be >= 1 or null (all of the minibatch's episode prefixes), got {m.sequences}")
    if m.context == "episode" and (m.predictor_every != 1 or m.grad_norm_ks):
        raise UserError("mi.context=episode does not yet combine with mi.predictor_every > 1 or mi.grad_norm_ks")
    if not (0.0 <= p.gamma <= 1.0 and 0.0 <= p.gae_lambda <= 1.0):
        raise UserError("ppo.gamma and ppo.gae_lambda must be in [0, 1]")
    if p.clip_eps <= 0 or p.max_grad_norm <= 0 or p.reward_scaling <= 0:
        raise UserError("ppo.clip_eps, ppo.max_grad_norm and ppo.reward_scaling must be > 0")
    if p.target_kl is not None and not p.target_kl > 0:
        raise UserError(f"ppo.target_kl must be > 0 or null (off), got {p.target_kl}")
    if p.final_kl_warn is not None and not p.final_kl_warn > 0:
        raise UserError(f"ppo.final_kl_warn must be > 0 or null (never warn), got {p.final_kl_warn}")
    if p.lr_final is not None and not p.lr_final >= 0:
        raise UserError(f"ppo.lr_final must be >= 0 or null (constant train.lr), got {p.lr_final}")
    if cfg.eval.episodes < 4:
        raise UserError(f"eval.episodes must be >= 4 (half fit the evaluation predictor, half test it), got {cfg.eval.episodes}")
