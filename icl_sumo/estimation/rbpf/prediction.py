"""Prediction and the prior: the common errors' time update (:func:`predict_bias`, shared
with the exact filter; :func:`predict`, a bank's), and the draws from the prior made
consistent with the pseudo-range residuals: a new filter's particles
(:func:`condition_prior`), a rising satellite's column (:func:`condition_new_columns`,
:func:`condition_risen`).
"""

from __future__ import annotations

import numpy as np

from .inputs import FixInput


def predict_bias(bias_m: np.ndarray, dt_s: float, config, rng: np.random.Generator, sigma_m=None,
                 tau_s=None) -> np.ndarray:
    """The common-error prediction shared by the fast and the exact filter, ``[..., S]``.

    ``estimation.dynamics = "gauss_markov"`` (the default): each satellite's common error is
    the first-order Gauss-Markov process of the receivers' error budget, discretised
    exactly, ``C <- a C + sqrt(1 - a^2) sigma w`` with ``a = exp(-dt / tau)``, ``sigma_m[S]``
    and ``tau_s[S]`` the budget's 1-sigma and correlation time of each column
    (:func:`icl_sumo.gnss.errors.common_sigma_m`, :func:`~icl_sumo.gnss.errors.common_tau_s`;
    None: ``estimation.prior_sigma_m``, ``estimation.common_tau_s``): a filter that the
    roads tell nothing keeps the prior's width instead of spreading without bound.
    ``"random_walk"`` (the paper's): ``C <- C + sigma_rw sqrt(dt) w`` (pulled back to 0 with
    ``bias_tau_s`` when it is positive). One standard-normal draw of the particles' shape
    either way (none when ``dt = 0``)."""
    dt = max(float(dt_s), 0.0)
    out = bias_m
    if getattr(config, "dynamics", "random_walk") == "gauss_markov":
        if dt <= 0.0 or not out.size:
            return out
        sig = np.asarray(config.prior_sigma_m if sigma_m is None else sigma_m, float)
        tau = np.asarray(config.common_tau_s if tau_s is None else tau_s, float)
        a = np.exp(-dt / tau)
        return out * a + (sig * np.sqrt(1.0 - a * a)) * rng.standard_normal(out.shape)
    if config.bias_tau_s > 0.0 and out.size:
        out = out * np.exp(-dt / config.bias_tau_s)
    sig = config.random_walk_sigma_mps * np.sqrt(dt)
    if sig > 0.0 and out.size:
        out = out + sig * rng.standard_normal(out.shape)
    return out



def predict(state, dt_s: float, config, rng: np.random.Generator) -> None:
    """A bank's prediction (``state``: :class:`.state.BankState`): the common errors'
    Gauss-Markov (or random-walk) step with each column's prior 1-sigma and correlation
    time (one draw ``[F, P, S]``, :func:`predict_bias`), and the bank's clock advanced by
    ``dt_s``."""
    state.bias_m = predict_bias(state.bias_m, dt_s, config, rng, state.prior_sigma_m, state.prior_tau_s)
    state.dt_s = max(float(dt_s), 0.0)
    state.t_s += state.dt_s


def condition_prior(bias_m: np.ndarray, prior_sigma_m, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Turn prior draws into draws from prior x residual likelihood (a Gaussian).

    ``bias_m[n, P, S]`` were drawn as ``prior_sigma * z`` (z standard normal;
    ``prior_sigma_m`` a scalar or ``[S]``); ``a[n, S, S]`` and ``b[n, S]`` are the summed
    residual information ``sum_i A_i`` and ``sum_i A_i nu_i`` of each filter's members. The
    posterior is ``N(mu, Sigma)`` with ``Sigma^-1 = diag(1 / sigma^2) + a`` and ``mu = Sigma
    b``; returns ``mu + L z`` with ``L L^T = Sigma``. Used when a filter starts, so that its
    particles are spread only along the directions the pseudo-ranges cannot see (the ones
    the road constraints resolve), instead of collapsing onto one prior draw at the first
    residual update.
    """
    sig = np.broadcast_to(np.asarray(prior_sigma_m, float), np.shape(bias_m)[-1:])  # [S] (a scalar: one for all)
    z = np.asarray(bias_m, float) / sig
    s = z.shape[-1]
    prec = np.asarray(a, float) + np.eye(s) / np.square(sig)
    cov = np.linalg.inv(prec)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    mu = np.einsum("nst,nt->ns", cov, np.asarray(b, float))
    chol = np.linalg.cholesky(cov)
    return mu[:, None, :] + np.einsum("nst,npt->nps", chol, z)


def condition_new_columns(bias_m: np.ndarray, new: np.ndarray, prior_sigma_m, a: np.ndarray,
                          b: np.ndarray) -> np.ndarray:
    """Redraw the columns ``new[S]`` of particles ``bias_m[n, P, S]`` (drawn as ``prior_sigma *
    z``) from their conditional given the particle's other columns ``o``: with the residual
    information of each filter's members summed, ``a[n, S, S]`` and ``b[n, S]``, and the
    prior ``N(0, diag(prior_sigma^2))`` (``prior_sigma_m``: a scalar or ``[S]``), the new
    columns are ``N(m, L^-1)`` with ``L = a_nn + diag(1 / sigma_n^2)``, ``m = L^-1 (b_n -
    a_no C_o)``; returns ``m + chol(L^-1) z`` (the same z: no new random numbers). Used when
    a satellite rises: the particles' positions then stay where the residuals put them
    instead of moving by a prior draw.
    """
    out = np.array(bias_m, float)
    n = np.asarray(new, bool)
    if not n.any():
        return out
    o = ~n
    sig = np.broadcast_to(np.asarray(prior_sigma_m, float), n.shape)[n]  # [N] (a scalar: the same for all)
    z = out[..., n] / sig  # [n, P, N]
    ann = a[:, n][:, :, n] + np.eye(int(n.sum())) / np.square(sig)  # [n, N, N]
    ano = a[:, n][:, :, o]  # [n, N, O]
    cov = np.linalg.inv(ann)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    rhs = b[:, n][:, None, :] - np.einsum("fno,fpo->fpn", ano, out[..., o])  # [n, P, N]
    mean = np.einsum("fmn,fpn->fpm", cov, rhs)
    chol = np.linalg.cholesky(cov)
    out[..., n] = mean + np.einsum("fmn,fpn->fpm", chol, z)
    return out



def residual_sums(fix: FixInput, pv: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The residual information of each filter's members summed, ``a_f[R, S, S] = sum_i
    A_i`` and ``b_f[R, S] = sum_i A_i nu_i``, for pairs with vehicles ``pv[K]`` grouped by
    filter (``starts[R]``: each filter's first pair)."""
    a_i = np.asarray(fix.resid_a, float)[pv]  # [K, S, S]
    b_i = np.einsum("kst,kt->ks", a_i, np.asarray(fix.resid_nu_m, float)[pv])
    return np.add.reduceat(a_i, starts, axis=0), np.add.reduceat(b_i, starts, axis=0)


def condition_risen(state, pv, starts, rows, fix: FixInput) -> np.ndarray:
    """The columns of satellites that rose since a filter's last update redrawn from
    their conditional given each particle's other columns and the members' residuals
    (:func:`condition_new_columns`), per filter of this update (``rows[R]``, their pairs'
    vehicles ``pv[K]`` grouped by filter from ``starts[R]``) for the columns it still
    holds as prior draws (``state.rise_wait``). Returns the mask ``[F]`` of the filters
    redrawn."""
    done = np.zeros(state.n_filters, dtype=bool)
    wait = state.rise_wait[rows]  # [R, S]
    take = wait.any(axis=1)
    if not take.any():
        return done
    a_f, b_f = residual_sums(fix, pv, starts)
    patterns, which = np.unique(wait[take], axis=0, return_inverse=True)
    which = np.asarray(which).ravel()
    idx = np.flatnonzero(take)
    for j, cols in enumerate(patterns):  # usually one pattern: the satellites that rose together
        sel = idx[which == j]
        r = rows[sel]
        state.bias_m[r] = condition_new_columns(state.bias_m[r], cols, state.prior_sigma_m, a_f[sel], b_f[sel])
        state.rise_wait[r] = False
        done[r] = True
    return done
