"""The reduction benchmark's peer: a straightforward vectorised numpy/scipy reduction of a
wide Parquet timestream file, doing the stages `hotspot reduce` does by default, so the
benchmark can quote how many times faster hotspot is. Run by `cargo bench --bench
reduction` only where python3 has numpy, scipy and pyarrow; never by the tests.

usage: numpy_reduce.py TIMESTREAMS.parquet CHANNELS_CSV RUNDIR OUTDIR

Stages (each timed; one JSON line on stdout):
- read: pyarrow reads the time column and the mapped channel columns (also timed alone,
  as the "bare read" of the file);
- despike: per channel, median and MAD; samples beyond 6 robust sigma (dilated by 2)
  are masked;
- lock-in: per dwell window, a least-squares fit of offset + slope + cos + sin at the chop
  frequency for every channel at once (masked samples weighted 0); amplitude and phase;
- phase: each channel's phase from its brightest dwells; values projected onto it;
- co-add: per (feed, pol), channel gains against the mean map, inverse-variance co-add;
- grid: each dwell's value into its (row, col);
- fit: a 2-D elliptical Gaussian per map with scipy.optimize.curve_fit;
- write: maps and fits as CSV.
"""
import csv
import json
import math
import os
import sys
import time

import numpy as np
import pyarrow.parquet as pq
from scipy.optimize import curve_fit


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def gaussian(xy, x0, y0, sa, sb, theta, amp, offset):
    x, y = xy
    c, s = np.cos(theta), np.sin(theta)
    u = (x - x0) * c + (y - y0) * s
    v = -(x - x0) * s + (y - y0) * c
    return amp * np.exp(-0.5 * ((u / sa) ** 2 + (v / sb) ** 2)) + offset


def bare_read(path, channels_csv):
    """The bare pyarrow read of the columns the reduction reads, alone in a fresh process
    (the baseline hotspot's core reduction is compared with)."""
    names = [c["channel"] for c in read_csv(channels_csv) if c["good"] == "1"]
    clock = time.perf_counter()
    table = pq.read_table(path, columns=["t"] + names)
    seconds = time.perf_counter() - clock
    del table
    print(json.dumps({"bare_read_s": seconds}))


def main():
    if sys.argv[1] == "--bare-read":
        return bare_read(*sys.argv[2:4])
    path, channels_csv, run, out = sys.argv[1:5]
    os.makedirs(out, exist_ok=True)
    stages = {}

    started = time.perf_counter()
    channels = [c for c in read_csv(channels_csv) if c["good"] == "1"]
    names = [c["channel"] for c in channels]
    table = pq.read_table(path, columns=["t"] + names)
    t = table.column("t").to_numpy()
    data = np.stack([table.column(n).to_numpy().astype(np.float32) for n in names])  # [channel, sample]
    stages["read"] = time.perf_counter() - started

    clock = time.perf_counter()
    median = np.median(data, axis=1, keepdims=True)
    mad = np.median(np.abs(data - median), axis=1, keepdims=True) * 1.4826
    spikes = np.abs(data - median) > 6.0 * np.maximum(mad, 1e-12)
    for shift in (1, 2):
        spikes[:, shift:] |= spikes[:, :-shift]
        spikes[:, :-shift] |= spikes[:, shift:]
    weights = (~spikes).astype(np.float32)
    stages["despike"] = time.perf_counter() - clock

    clock = time.perf_counter()
    dwells = [d for d in read_csv(os.path.join(run, "dwells.csv"))]
    edges = read_csv(os.path.join(run, "chop_edges.csv"))
    first_on = {}
    for e in edges:
        if e["state"] == "1":
            first_on.setdefault(e["point_id"], float(e["t"]))
    amplitudes = np.zeros((len(names), len(dwells)), dtype=complex)
    sigmas = np.zeros((len(names), len(dwells)))
    for k, d in enumerate(dwells):
        t0, t1, hz = float(d["t_start"]), float(d["t_end"]), float(d["chop_hz"])
        lo, hi = np.searchsorted(t, [t0, t1])
        tt = t[lo:hi] - t0
        phase = 2 * np.pi * hz * (t[lo:hi] - first_on.get(d["point_id"], t0))
        design = np.stack([np.ones_like(tt), tt, np.cos(phase), np.sin(phase)], axis=1)  # [sample, 4]
        y = data[:, lo:hi].astype(np.float64)
        w = weights[:, lo:hi].astype(np.float64)
        # Weighted normal equations of every channel at once: (AᵀWA) c = AᵀWy.
        normal = np.einsum("cs,si,sj->cij", w, design, design)
        rhs = np.einsum("cs,si->ci", w * y, design)
        coefficients = np.linalg.solve(normal, rhs[..., None])[..., 0]
        model = coefficients @ design.T
        dof = np.maximum(w.sum(axis=1) - 4, 1)
        residual = (w * (y - model) ** 2).sum(axis=1) / dof
        amplitudes[:, k] = coefficients[:, 2] + 1j * coefficients[:, 3]
        # Variance of a cos/sin coefficient: sigma^2 * 2 / n.
        sigmas[:, k] = np.sqrt(residual * 2.0 / max(hi - lo, 1))
    stages["lock-in"] = time.perf_counter() - clock

    clock = time.perf_counter()
    brightest = np.argsort(-np.abs(amplitudes), axis=1)[:, :10]
    phases = np.array([np.angle(np.sum(amplitudes[j, brightest[j]])) for j in range(len(names))])
    in_phase = np.real(amplitudes * np.exp(-1j * phases)[:, None])
    stages["phase"] = time.perf_counter() - clock

    clock = time.perf_counter()
    groups = {}
    for j, c in enumerate(channels):
        groups.setdefault((int(c["feed"]), int(c["pol"])), []).append(j)
    maps = {}
    for key, members in groups.items():
        values, errors = in_phase[members], sigmas[members]
        reference = values.mean(axis=0)
        gains = (values * reference).sum(axis=1) / max((reference * reference).sum(), 1e-300)
        gains = np.where(gains > 0, gains / gains[gains > 0].mean(), np.nan)
        scaled, scaled_errors = values / gains[:, None], errors / np.abs(gains)[:, None]
        w = np.where(np.isfinite(scaled), 1.0 / scaled_errors**2, 0.0)
        combined = np.nansum(scaled * w, axis=0) / w.sum(axis=0)
        maps[key] = (combined, 1.0 / np.sqrt(w.sum(axis=0)))
    stages["co-add"] = time.perf_counter() - clock

    clock = time.perf_counter()
    rows = np.array([int(d["row"]) for d in dwells])
    cols = np.array([int(d["col"]) for d in dwells])
    xs = np.array([float(d["x_m"]) for d in dwells])
    ys = np.array([float(d["y_m"]) for d in dwells])
    grids = {}
    for key, (value, sigma) in maps.items():
        image = np.full((rows.max() + 1, cols.max() + 1), np.nan)
        image[rows, cols] = value
        grids[key] = image
    stages["grid"] = time.perf_counter() - clock

    clock = time.perf_counter()
    fits = {}
    for key, (value, sigma) in maps.items():
        peak = np.nanargmax(value)
        start = [xs[peak], ys[peak], 0.02, 0.02, 0.0, value[peak], 0.0]
        try:
            p, cov = curve_fit(gaussian, (xs, ys), value, p0=start, sigma=sigma, absolute_sigma=False, maxfev=2000)
            fits[key] = (p, np.sqrt(np.diag(cov)))
        except RuntimeError:
            fits[key] = (np.full(7, np.nan), np.full(7, np.nan))
    stages["fit"] = time.perf_counter() - clock

    clock = time.perf_counter()
    with open(os.path.join(out, "maps.csv"), "w") as f:
        f.write("feed,pol,row,col,x_m,y_m,value,sigma\n")
        for (feed, pol), (value, sigma) in maps.items():
            for k in range(len(dwells)):
                f.write(f"{feed},{pol},{rows[k]},{cols[k]},{xs[k]},{ys[k]},{value[k]},{sigma[k]}\n")
    with open(os.path.join(out, "fits.csv"), "w") as f:
        f.write("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m\n")
        k = 2.0 * math.sqrt(2.0 * math.log(2.0))
        for (feed, pol), (p, _) in sorted(fits.items()):
            f.write(f"{feed},{pol},{p[0]},{p[1]},{abs(p[2]) * k},{abs(p[3]) * k}\n")
    stages["write"] = time.perf_counter() - clock
    total = time.perf_counter() - started

    converged = sum(1 for p, _ in fits.values() if np.all(np.isfinite(p)))
    print(json.dumps({"total_s": total, "stages": stages, "maps": len(maps), "converged": converged}))


if __name__ == "__main__":
    main()
