"""Mutual-information estimators for auditing, independent of any training discriminator.

All in nats, on NumPy arrays (auditing runs outside jit):

- :func:`plugin_mi_mm`: discrete X (rows are symbols, e.g. action sequences) and discrete U,
  plug-in with the Miller-Madow bias correction.
- :func:`ksg_mi`: continuous X, Y; Kraskov-Stoegbauer-Grassberger estimator 1 (k-nearest
  neighbours, max-norm), through scipy's cKDTree.
- :func:`knn_mi_discrete`: discrete U, continuous X; Ross (2014) k-nearest-neighbour estimator
  (the one scikit-learn's ``mutual_info_classif`` uses).
- :func:`classifier_mi_bound`: a fresh classifier trained on one half and scored on the other:
  H(U) - cross-entropy is a lower bound on I(X;U) (up to the sampling error of the test half),
  and the classifier's accuracy is that of a concrete adversary.
- :func:`gaussian_classifier_bound`: the same held-out bound with a Gaussian (QDA) classifier of a
  discrete variable from a continuous one (closed form, no training loop).
- :func:`bootstrap_ci`: percentile bootstrap interval of any of them.
"""

from __future__ import annotations

import numpy as np
from scipy.special import digamma


def _symbols(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim == 1:
        return np.unique(x, return_inverse=True)[1].reshape(-1)
    return np.unique(x.reshape(len(x), -1), axis=0, return_inverse=True)[1].reshape(-1)


def entropy_plugin(u: np.ndarray) -> float:
    p = np.bincount(_symbols(u)) / len(u)
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


def plugin_mi_mm(x: np.ndarray, u: np.ndarray, miller_madow: bool = True) -> float:
    """I(X;U) of discrete samples (x: [N] or [N, d] rows as symbols; u: [N])."""
    return plugin_mi_mm_ids(_symbols(x), _symbols(u), miller_madow)


def plugin_mi_mm_ids(xs: np.ndarray, us: np.ndarray, miller_madow: bool = True) -> float:
    """``plugin_mi_mm`` of samples already coded as non-negative integer ids (``_symbols``), e.g. a
    bootstrap resample of coded samples: ids that do not occur are ignored."""
    n = len(xs)
    n_u = int(us.max()) + 1
    joint = np.bincount(xs * n_u + us, minlength=(int(xs.max()) + 1) * n_u).reshape(-1, n_u)
    p = joint / n
    px, pu = p.sum(1, keepdims=True), p.sum(0, keepdims=True)
    nz = p > 0
    mi = float((p[nz] * np.log(p[nz] / (px @ pu)[nz])).sum())
    if miller_madow:
        k_xu, k_x, k_u = nz.sum(), (px > 0).sum(), (pu > 0).sum()
        mi -= (k_xu - k_x - k_u + 1) / (2.0 * n)
    return mi


def ksg_mi(x: np.ndarray, y: np.ndarray, k: int = 3) -> float:
    """KSG estimator 1 of I(X;Y) for continuous samples x [N, dx], y [N, dy]."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, float).reshape(len(x), -1)
    y = np.asarray(y, float).reshape(len(y), -1)
    n = len(x)
    xy = np.hstack([x, y])
    eps = cKDTree(xy).query(xy, k=k + 1, p=np.inf)[0][:, -1]
    r = np.nextafter(eps, 0)
    nx = cKDTree(x).query_ball_point(x, r, p=np.inf, return_length=True) - 1
    ny = cKDTree(y).query_ball_point(y, r, p=np.inf, return_length=True) - 1
    return float(max(0.0, digamma(k) + digamma(n) - np.mean(digamma(nx + 1) + digamma(ny + 1))))


def knn_mi_discrete(x: np.ndarray, u: np.ndarray, k: int = 3) -> float:
    """Ross (2014) estimator of I(X;U) for continuous x [N, d] and discrete u [N]."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, float).reshape(len(x), -1)
    u = _symbols(u)
    n = len(x)
    radius = np.empty(n)
    k_used = np.empty(n)
    n_label = np.empty(n)
    for label in np.unique(u):
        mask = u == label
        count = mask.sum()
        n_label[mask] = count
        if count > 1:
            kk = min(k, count - 1)
            d = cKDTree(x[mask]).query(x[mask], k=kk + 1, p=np.inf)[0][:, -1]
            radius[mask] = np.nextafter(d, 0)
            k_used[mask] = kk
        else:
            radius[mask], k_used[mask] = 0.0, 0
    keep = k_used > 0
    m = cKDTree(x).query_ball_point(x[keep], radius[keep], p=np.inf, return_length=True)
    mi = digamma(n) + np.mean(digamma(k_used[keep])) - np.mean(digamma(n_label[keep])) - np.mean(digamma(m))
    return float(max(0.0, mi))


def _one_hot_features(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype.kind in "iub":  # discrete columns: one-hot each
        x = x.reshape(len(x), -1)
        cols = [np.eye(int(x[:, j].max()) + 1)[x[:, j]] for j in range(x.shape[1])]
        return np.hstack(cols).astype(np.float32)
    return np.asarray(x, np.float32).reshape(len(x), -1)


def classifier_mi_bound(x: np.ndarray, u: np.ndarray, seed: int = 0, steps: int = 600, hidden: int = 64):
    """Held-out cross-entropy bound. Returns dict(mi, accuracy, base_rate, test_losses, test_hits).

    Trains a fresh MLP p(u|x) by Adam on a random half; on the other half
    I(X;U) >= H(U) - E[-log p(u|x)], where H(U) is the plug-in entropy of the training half.
    Discrete features are one-hot encoded per column (e.g. a_1..a_t).
    """
    import jax
    import jax.numpy as jnp
    import optax
    import flax.linen as nn

    feats = _one_hot_features(x)
    labels = _symbols(u)
    num_u = int(labels.max()) + 1
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(labels))
    half = len(labels) // 2
    tr, te = perm[:half], perm[half:]
    mu, sd = feats[tr].mean(0), feats[tr].std(0) + 1e-6
    f = (feats - mu) / sd

    class Net(nn.Module):
        @nn.compact
        def __call__(self, z):
            z = nn.relu(nn.Dense(hidden)(z))
            z = nn.relu(nn.Dense(hidden)(z))
            return nn.Dense(num_u)(z)

    net = Net()
    params = net.init(jax.random.PRNGKey(seed), jnp.zeros((1, f.shape[1])))
    tx = optax.adam(3e-3)
    opt = tx.init(params)
    xt, yt = jnp.asarray(f[tr]), jnp.asarray(labels[tr])

    def loss_fn(p, xb, yb):
        return optax.softmax_cross_entropy_with_integer_labels(net.apply(p, xb), yb).mean()

    @jax.jit
    def step(carry, key):
        p, o = carry
        idx = jax.random.randint(key, (min(512, half),), 0, half)
        g = jax.grad(loss_fn)(p, xt[idx], yt[idx])
        upd, o = tx.update(g, o, p)
        return (optax.apply_updates(p, upd), o), None

    (params, _), _ = jax.lax.scan(step, (params, opt), jax.random.split(jax.random.PRNGKey(seed + 1), steps))
    logits = net.apply(params, jnp.asarray(f[te]))
    losses = np.asarray(optax.softmax_cross_entropy_with_integer_labels(logits, jnp.asarray(labels[te])))
    hits = np.asarray(jnp.argmax(logits, -1) == jnp.asarray(labels[te]), float)
    h_u = entropy_plugin(labels[tr])
    base = float(np.bincount(labels[tr], minlength=num_u).max() / half)
    return {"mi": h_u - float(losses.mean()), "accuracy": float(hits.mean()), "base_rate": base,
            "h_u": h_u, "test_losses": losses, "test_hits": hits}


def gaussian_classifier_bound(x: np.ndarray, labels: np.ndarray, seed: int = 0, alpha: float = 0.5) -> dict:
    """Held-out Gaussian (QDA) classifier bound on I(X;A) for continuous x [N, d], discrete labels [N].

    On a random half, fits p(a) (smoothed counts) and x | a ~ N(mu_a, Sigma_a) by maximum
    likelihood (a class seen fewer than d + 2 times gets the pooled moments); on the other half,
    q(a|x) by Bayes' rule gives I(X;A) >= H(A) - E[-log q(a|x)] (H(A): plug-in, training half).
    Returns dict(mi, accuracy, base_rate, h_u, test_losses, test_hits), like classifier_mi_bound.
    """
    from scipy.special import logsumexp

    x = np.asarray(x, float).reshape(len(x), -1)
    a = _symbols(labels)
    n, d = x.shape
    num = int(a.max()) + 1
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    tr, te = perm[: n // 2], perm[n // 2:]
    counts = np.bincount(a[tr], minlength=num)
    prior = (counts + alpha) / (len(tr) + alpha * num)
    pooled_mu = x[tr].mean(0)
    pooled_cov = np.atleast_2d(np.cov(x[tr].T, bias=True)) + 1e-9 * np.eye(d)
    log_lik = np.empty((len(te), num))
    for k in range(num):
        xk = x[tr][a[tr] == k]
        mu, cov = (xk.mean(0), np.atleast_2d(np.cov(xk.T, bias=True)) + 1e-9 * np.eye(d)) if len(xk) >= d + 2 \
            else (pooled_mu, pooled_cov)
        diff = x[te] - mu
        _, logdet = np.linalg.slogdet(cov)
        maha = np.einsum("nd,de,ne->n", diff, np.linalg.inv(cov), diff)
        log_lik[:, k] = -0.5 * (maha + logdet + d * np.log(2 * np.pi))
    log_post = np.log(prior)[None] + log_lik
    log_post -= logsumexp(log_post, axis=1, keepdims=True)
    losses = -log_post[np.arange(len(te)), a[te]]
    hits = (np.argmax(log_post, 1) == a[te]).astype(float)
    h_a = entropy_plugin(a[tr])
    return {"mi": h_a - float(losses.mean()), "accuracy": float(hits.mean()), "base_rate": float(prior.max()),
            "h_u": h_a, "test_losses": losses, "test_hits": hits}


def fold_ci(stat, *arrays, folds: int = 5, level_z: float = 1.96, seed: int = 0):
    """Interval for estimators that cannot be bootstrapped (kNN: resampled duplicates sit at
    distance 0): the full-sample estimate +- z * sd(fold estimates) / sqrt(folds), from
    disjoint folds (an estimate's sd scales as 1/sqrt(n)); (lo, hi)."""
    rng = np.random.default_rng(seed)
    n = len(arrays[0])
    perm = rng.permutation(n)
    vals = [stat(*(a[idx] for a in arrays)) for idx in np.array_split(perm, folds)]
    est = stat(*arrays)
    half = level_z * float(np.std(vals, ddof=1)) / np.sqrt(folds)
    return est - half, est + half


def bootstrap_ci(stat, *arrays, n_boot: int = 200, level: float = 0.95, seed: int = 0):
    """Percentile bootstrap interval of stat(*arrays) resampling rows jointly; (lo, hi)."""
    rng = np.random.default_rng(seed)
    n = len(arrays[0])
    vals = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        vals.append(stat(*(a[idx] for a in arrays)))
    lo, hi = np.quantile(vals, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def bound_ci(h_u: float, test_losses, n_boot: int = 200, seed: int = 0) -> list:
    """Bootstrap interval [lo, hi] of a held-out cross-entropy bound H(U) - mean(test_losses)
    (``classifier_mi_bound``, ``count_classifier``): the loss interval, reflected."""
    lo, hi = bootstrap_ci(lambda z: float(np.mean(z)), np.asarray(test_losses), n_boot=n_boot, seed=seed)
    return [h_u - hi, h_u - lo]
