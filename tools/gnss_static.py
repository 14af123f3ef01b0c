"""Static GNSS check: receivers at fixed points in Ann Arbor for one hour.

Prints visible satellites, HDOP, horizontal error RMS / 95th percentile (WLS and EKF),
the error autocorrelation time, and the correlation of the errors of two receivers
500 m apart; writes a PNG figure.

    python tools/gnss_static.py [--hours 1] [--rate 1] [--seed 1] [--out gnss_static.png]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def autocorr_time_s(e: np.ndarray, dt_s: float) -> float:
    """Lag at which the autocorrelation of ``e`` first drops below 1/e."""
    e = e - e.mean()
    n = e.size
    f = np.fft.rfft(e, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac /= ac[0]
    below = np.flatnonzero(ac < np.exp(-1))
    return float(below[0] * dt_s) if below.size else float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=1.0, help="epochs per second")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="gnss_static.png")
    args = ap.parse_args()

    from icl_sumo.gnss.config import GnssConfig
    from icl_sumo.gnss.config import ReceiverConfig
    from icl_sumo.gnss.receiver import ReceiverBank
    from icl_sumo.gnss.solution import wls_fix
    from icl_sumo.gnss.simulator import GnssSimulator
    from icl_sumo.network.geo import GeoFrame

    frame = GeoFrame.ann_arbor()
    cfg = GnssConfig(epoch_rate_hz=args.rate)
    sim = GnssSimulator(cfg, frame, np.random.SeedSequence(args.seed))
    ids = ["a", "b"]
    x = sim.ref_xy_m[0] + np.array([0.0, 500.0])
    y = np.full(2, sim.ref_xy_m[1])
    bank = ReceiverBank(frame, ReceiverConfig(kind="ekf"))
    ts = np.arange(0.0, args.hours * 3600.0, 1.0 / args.rate)
    n_sats, hdop, ew, ee, common_rms = [], [], [], [], []
    t0 = time.perf_counter()
    for t in ts:
        ep = sim.epoch(t, ids, x, y)
        fw = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, frame, sigma_m=ep.observed.sigma_m, valid=ep.observed.valid)
        fe = bank.step(t, ids, ep.observed.pr_m, ep.observed.sat_ecef_m, ep.observed.valid, ep.observed.sigma_m)
        n_sats.append(ep.observed.prn.size)
        hdop.append(fw.hdop[0])
        ew.append(fw.xy_m - ep.truth.truth_xy_m)
        ee.append(fe.xy_m - ep.truth.truth_xy_m)
        common_rms.append(np.sqrt(np.mean(ep.truth.common_m**2)))
    wall = time.perf_counter() - t0
    ew, ee = np.array(ew), np.array(ee)  # [T, 2 receivers, 2 (x, y)]
    n_sats, hdop = np.array(n_sats), np.array(hdop)
    dt = 1.0 / args.rate
    skip = int(60 * args.rate)  # EKF settling

    print(f"{ts.size} epochs at {args.rate:g} Hz from {cfg.start_utc}, {wall:.1f} s wall")
    print(f"visible satellites: min {n_sats.min()}  max {n_sats.max()}  mean {n_sats.mean():.1f}")
    print(f"HDOP: min {np.nanmin(hdop):.2f}  max {np.nanmax(hdop):.2f}  mean {np.nanmean(hdop):.2f}")
    print(f"common error RMS over satellites (mean over time): {np.mean(common_rms):.2f} m")
    for name, e in (("WLS", ew), ("EKF", ee[skip:])):
        h = np.linalg.norm(e[:, 0], axis=-1)
        rms = np.sqrt(np.mean(h**2))
        p95 = np.percentile(h, 95)
        tau = [autocorr_time_s(e[:, 0, k], dt) for k in range(2)]
        corr = [np.corrcoef(e[:, 0, k], e[:, 1, k])[0, 1] for k in range(2)]
        # about zero (not mean-removed): the slow common part (tau >= 30 min) is nearly a
        # constant offset within one hour, which the centred correlation discards
        corr0 = [np.sum(e[:, 0, k] * e[:, 1, k]) / np.sqrt(np.sum(e[:, 0, k] ** 2) * np.sum(e[:, 1, k] ** 2)) for k in range(2)]
        mean = e[:, 0].mean(axis=0)
        print(
            f"{name}: horizontal error RMS {rms:.2f} m, 95% {p95:.2f} m, mean x/y {mean[0]:+.2f}/{mean[1]:+.2f} m,"
            f" autocorr time x/y {tau[0]:.0f}/{tau[1]:.0f} s, correlation at 500 m centred x/y {corr[0]:.2f}/{corr[1]:.2f},"
            f" about zero x/y {corr0[0]:.2f}/{corr0[1]:.2f}"
        )

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    tm = ts / 60.0
    ax[0, 0].plot(tm, np.linalg.norm(ew[:, 0], axis=-1), lw=0.5, label="WLS A")
    ax[0, 0].plot(tm, np.linalg.norm(ee[:, 0], axis=-1), lw=1.0, label="EKF A")
    ax[0, 0].plot(tm, np.linalg.norm(ee[:, 1], axis=-1), lw=1.0, label="EKF B (500 m east)")
    ax[0, 0].set(xlabel="time [min]", ylabel="horizontal error [m]", ylim=(0, None))
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].scatter(ew[:, 0, 0], ew[:, 0, 1], s=1, alpha=0.3, label="WLS")
    ax[0, 1].scatter(ee[skip:, 0, 0], ee[skip:, 0, 1], s=1, alpha=0.5, label="EKF")
    ax[0, 1].set(xlabel="error x (~east) [m]", ylabel="error y (~north) [m]", aspect="equal")
    ax[0, 1].legend(fontsize=8)
    ax[1, 0].plot(tm, ee[:, 0, 0], lw=0.8, label="A x")
    ax[1, 0].plot(tm, ee[:, 1, 0], lw=0.8, label="B x")
    ax[1, 0].plot(tm, ee[:, 0, 1], lw=0.8, label="A y")
    ax[1, 0].plot(tm, ee[:, 1, 1], lw=0.8, label="B y")
    ax[1, 0].set(xlabel="time [min]", ylabel="EKF error [m]", title="two receivers 500 m apart")
    ax[1, 0].legend(fontsize=8)
    ax[1, 1].step(tm, n_sats, where="post", label="satellites")
    ax2 = ax[1, 1].twinx()
    ax2.plot(tm, hdop, color="C1", label="HDOP")
    ax[1, 1].set(xlabel="time [min]", ylabel="visible satellites")
    ax2.set_ylabel("HDOP")
    fig.suptitle(f"Static receivers, Ann Arbor, {cfg.start_utc}, seed {args.seed}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
