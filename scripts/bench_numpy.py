#!/usr/bin/env python3
"""What a careful user would script in numpy for one norm-optimal ILC update,
timed: the yardstick `scripts/bench.sh` holds `milc learn` against (issue 21:
N = 4000 at least 1000x faster than the dense lifted update, N = 40000 at
least 100x faster than the same O(N) recursion in numpy).

Not a test (CI does not run it; no test imports Python). Needs numpy only.

  scripts/bench_numpy.py --model MODEL.json [--lifted-n 4000] [--riccati-n 40000] [--check-n 300]

MODEL.json is `milc build-model -c configs/axis_x.toml -o MODEL.json`: the
learning model (A, B, C, D of H_M or H_D) and the weights q, r, s.

1. Lifted (eqs. 7-8): H built from the impulse response (Markov parameters
   D, CB, CAB, ...) as a block of lower-triangular Toeplitz matrices, one per
   input/output pair, then X = H' Wq H + Wr + Ws and
   f+ = X^-1 ((H' Wq H + Wr) f + H' Wq e) by numpy.linalg.solve (as
   f + X^-1 (H' Wq e - Ws f), the same equation).
2. Riccati (/work/shared/NOTES-riccati.md): the backward gain pass, the
   backward pass for p and kff and the forward pass for x and the increment,
   each a Python loop over the samples with numpy per sample.
3. A check that the two compute the same update (at --check-n samples, where
   the lifted one is quick): their largest difference relative to the update.

The times cover the update only (the signals are made in memory, nothing is
read or written): the whole `milc learn` process, parse and write included,
is held against them, which favours numpy.

The last line of output is one JSON object with the figures.
"""
import argparse
import json
import time

import numpy as np


def load(path):
    m = json.load(open(path))
    h = m["h"]
    a, b, c, d = (np.array(h[k], dtype=float) for k in ("a", "b", "c", "d"))
    w = m["weights"]
    return a, b, c, d, np.array(w["q"]), np.array(w["r"]), np.array(w["s"]), m["ts"]


def signals(n, n_in, n_out, ts):
    """A trial's error and feedforward: 0.2 s raised-cosine moves (the
    values do not change the cost)."""
    t = np.arange(n) * ts
    ph = (t % 0.2) / 0.2
    base = 2.0 * (1.0 - np.cos(2 * np.pi * ph))
    e = np.stack([1e-3 * base * (k + 1) * np.sin(2 * np.pi * 7 * t + k) for k in range(n_out)])
    f = np.stack([base * (0.5 + k) for k in range(n_in)])
    return e, f


def lifted(model, e, f):
    a, b, c, d, q, r, s, _ = model
    n_out, n = e.shape
    n_in = f.shape[0]
    # Markov parameters h_0 = D, h_k = C A^(k-1) B.
    mk = np.empty((n, n_out, n_in))
    mk[0] = d
    x = b.copy()
    for k in range(1, n):
        mk[k] = c @ x
        x = a @ x
    idx = np.subtract.outer(np.arange(n), np.arange(n))
    lower = idx >= 0
    idx = np.where(lower, idx, 0)
    big = np.zeros((n_out * n, n_in * n))
    for i in range(n_out):
        for j in range(n_in):
            big[i * n:(i + 1) * n, j * n:(j + 1) * n] = np.where(lower, mk[idx, i, j], 0.0)
    wq = np.repeat(q, n)
    wr = np.repeat(r, n)
    ws = np.repeat(s, n)
    htq = big.T * wq
    hqh = htq @ big
    fv = f.reshape(-1)
    # f+ = X^-1 ((X - Ws) f + H' Wq e) = f + X^-1 (H' Wq e - Ws f): solved
    # for the increment, which keeps the digits f's size would cancel.
    rhs = htq @ e.reshape(-1) - ws * fv
    hqh[np.diag_indices_from(hqh)] += wr + ws
    return f + np.linalg.solve(hqh, rhs).reshape(n_in, n)


def riccati(model, e, f):
    a, b, c, d, q, r, s, _ = model
    n_out, n = e.shape
    n_in = f.shape[0]
    Q = np.diag(q)
    qx = c.T @ Q @ c
    nx = c.T @ Q @ d
    ru = d.T @ Q @ d + np.diag(r) + np.diag(s)
    nst = a.shape[0]
    # Gains (backward): G_k, K_k.
    p = np.zeros((nst, nst))
    gk = np.empty((n, n_in, n_in))
    kk = np.empty((n, n_in, nst))
    for k in range(n - 1, -1, -1):
        bp = b.T @ p
        g = ru + bp @ b
        kgain = np.linalg.solve(g, nx.T + bp @ a)
        p = qx + a.T @ p @ a - kgain.T @ g @ kgain
        p = 0.5 * (p + p.T)
        gk[k] = g
        kk[k] = kgain
    # Data, backward: p_k, kff_k.
    cq = c.T @ Q
    dq = d.T @ Q
    sd = np.diag(s)
    pv = np.zeros(nst)
    kff = np.empty((n, n_in))
    for k in range(n - 1, -1, -1):
        ru_k = sd @ f[:, k] - dq @ e[:, k]
        rho = ru_k + b.T @ pv
        kff[k] = np.linalg.solve(gk[k], rho)
        pv = -cq @ e[:, k] + a.T @ pv - kk[k].T @ rho
    # Forward: the increment.
    x = np.zeros(nst)
    out = np.empty((n_in, n))
    for k in range(n):
        dk = -kk[k] @ x - kff[k]
        out[:, k] = f[:, k] + dk
        x = a @ x + b @ dk
    return out


def timed(fn, *args):
    t0 = time.perf_counter()
    v = fn(*args)
    return time.perf_counter() - t0, v


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="milc build-model output (JSON)")
    ap.add_argument("--lifted-n", type=int, default=4000)
    ap.add_argument("--riccati-n", type=int, default=40000)
    ap.add_argument("--check-n", type=int, default=300)
    a = ap.parse_args()
    model = load(a.model)
    n_out, n_in = model[3].shape
    ts = model[7]

    e, f = signals(a.check_n, n_in, n_out, ts)
    fl = lifted(model, e, f)
    fr = riccati(model, e, f)
    # Relative to the size of the increment, per input channel: the two
    # routes agree to the conditioning of X (NOTES-riccati.md: ~5e-9 on the
    # shipped axis, cond(X) ~ 6e11).
    check = max(
        float(np.max(np.abs(fl[i] - fr[i])) / max(np.max(np.abs(fr[i] - f[i])), 1e-300))
        for i in range(n_in)
    )
    print(f"check, N = {a.check_n}: lifted vs Riccati update, largest difference / largest increment: {check:.2e}")

    e, f = signals(a.lifted_n, n_in, n_out, ts)
    t_l, _ = timed(lifted, model, e, f)
    print(f"numpy lifted update (eqs. 7-8, numpy.linalg.solve), N = {a.lifted_n}: {t_l:.2f} s")
    e, f = signals(a.riccati_n, n_in, n_out, ts)
    t_r, _ = timed(riccati, model, e, f)
    print(f"numpy O(N) Riccati update (Python loop), N = {a.riccati_n}: {t_r:.2f} s")
    print(json.dumps({
        "numpy": np.__version__,
        "check_n": a.check_n,
        "check_rel": check,
        "lifted_n": a.lifted_n,
        "lifted_s": t_l,
        "riccati_n": a.riccati_n,
        "riccati_s": t_r,
    }))


if __name__ == "__main__":
    main()
