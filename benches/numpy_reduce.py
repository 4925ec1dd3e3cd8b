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
- clock: the detector − mapper clock offset within ±1.5 s, as hotspot's automatic offset
  finds it: the 60 brightest dwells of the 48 quietest channels, their summed lock-in power
  every 40 ms of offset, the left corner of a least-squares trapezoid through the power near
  its peak, then twice the fundamental and third-harmonic phases with one lag per channel
  profiled out on a grid (and a 200-resample channel bootstrap for the interval);
- lock-in: per dwell window (first to last chop edge, phase from the middle of the first ON
  pulse, at the clock offset), a least-squares fit of offset + slope + cos + sin at the chop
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


def lockin(t, data, weights, window, offset, harmonics=(1,)):
    """Every channel's complex amplitudes at the given chop harmonics in one dwell window
    placed at `offset` (phase 0 at the middle of the first ON pulse, a lag giving a
    negative phase), with the σ of the fundamental."""
    start, end, t_mid, omega = window
    lo, hi = np.searchsorted(t, [start + offset, end + offset])
    if hi - lo < 2 * len(harmonics) + 3:
        return None
    v = omega * (t[lo:hi] - (t_mid + offset))
    columns = [np.ones_like(v), t[lo:hi] - (start + offset)]
    for k in harmonics:
        columns += [np.cos(k * v), np.sin(k * v)]
    design = np.stack(columns, axis=1)  # [sample, parameter]
    y = data[:, lo:hi].astype(np.float64)
    w = weights[:, lo:hi].astype(np.float64)
    # Weighted normal equations of every channel at once: (AᵀWA) c = AᵀWy.
    normal = np.einsum("cs,si,sj->cij", w, design, design, optimize=True)
    rhs = (w * y) @ design
    coefficients = np.linalg.solve(normal, rhs[..., None])[..., 0]
    model = coefficients @ design.T
    dof = np.maximum(w.sum(axis=1) - design.shape[1], 1)
    residual = (w * (y - model) ** 2).sum(axis=1) / dof
    amplitudes = np.stack([coefficients[:, 2 + 2 * j] - 1j * coefficients[:, 3 + 2 * j] for j in range(len(harmonics))], axis=1)
    # Variance of a cos/sin coefficient: sigma^2 * 2 / n.
    return amplitudes, np.sqrt(residual * 2.0 / (hi - lo))


def wrap(angle):
    return angle - 2 * np.pi * np.round(angle / (2 * np.pi))


def refine(t, data, weights, bright, offset, omega):
    """The offset corrected from the fundamental and third-harmonic phases of the brightest
    dwells (φ1 = −ωd − atan ωτ, φ3 = −3ωd − atan 3ωτ; τ ≥ 0 per channel profiled out), and
    its 68 % interval from resampling the channels."""
    results = [r for r in (lockin(t, data, weights, w, offset, (1, 3)) for w in bright) if r is not None]
    z1 = np.array([r[0][:, 0] for r in results])  # [dwell, channel]
    # An even square wave's third harmonic is negative: flipped, a lag-free detector's is 0.
    z3 = -np.array([r[0][:, 1] for r in results])
    sigma = np.array([r[1] for r in results])
    amplitude = np.abs(z1)
    top = np.argsort(-(amplitude**2).sum(axis=1))[:40]
    a = amplitude[top]
    m1, m3 = (a * z1[top]).sum(axis=0), (a * z3[top]).sum(axis=0)
    spread = np.sqrt(((a * sigma[top]) ** 2).sum(axis=0))
    p1, p3 = np.angle(m1), np.angle(m3)
    s1, s3 = np.maximum(spread / np.abs(m1), 1e-6), np.maximum(spread / np.abs(m3), 1e-6)
    quarter = 2 * np.pi / omega / 4
    grid = np.linspace(-quarter, quarter, 1001)
    x = omega * 0.0005 * np.arange(201)
    lag1, lag3 = np.arctan(x), np.arctan(3 * x)
    costs = np.empty((len(p1), len(grid)))
    for c in range(len(p1)):
        r1 = wrap(p1[c] + omega * grid[:, None] + lag1[None, :]) / s1[c]
        r3 = wrap(p3[c] + 3 * omega * grid[:, None] + lag3[None, :]) / s3[c]
        costs[c] = (r1**2 + r3**2).min(axis=1)
    best = grid[np.argmin(costs.sum(axis=0))]
    rng = np.random.default_rng(0x5EED)
    counts = np.array([np.bincount(rng.integers(0, len(p1), len(p1)), minlength=len(p1)) for _ in range(200)])
    resampled = np.sort(grid[np.argmin(counts @ costs, axis=1)])
    low, high = min(np.quantile(resampled, 0.16), best), max(np.quantile(resampled, 0.84), best)
    return offset + best, (offset + low, offset + high)


def clock_offset(t, data, weights, mad, windows, search=1.5, step=0.04):
    """The detector − mapper offset (s) and its 68 % interval."""
    # Dead channels (no noise at all) are not quiet ones: only those within a factor of
    # ten of the typical noise are candidates.
    typical = np.median(mad[:, 0])
    alive = np.flatnonzero((mad[:, 0] > 0.1 * typical) & (mad[:, 0] < 10 * typical))
    quiet = alive[np.argsort(mad[alive, 0])[:48]]
    data, weights = data[quiet], weights[quiet]
    scores = []
    for w in windows:
        r = lockin(t, data, weights, w, 0.0)
        scores.append(-np.inf if r is None else np.sum((np.abs(r[0][:, 0]) / np.maximum(r[1], 1e-30)) ** 2))
    bright = [windows[k] for k in np.argsort(scores)[::-1][:60]]
    omega, period = bright[0][3], 2 * np.pi / bright[0][3]
    offsets = np.arange(-search, search + step / 2, step)
    power = np.array(
        [sum(np.sum(np.abs(r[0]) ** 2) for r in (lockin(t, data, weights, w, x) for w in bright) if r is not None) for x in offsets]
    )
    near = np.abs(offsets - offsets[np.argmax(power)]) <= 3 * period
    x, y = offsets[near], power[near]
    # The power is flat while the window slides through its initial OFF half-period and
    # falls off either side: least-squares A − B·max(0, c − x, x − c − width), c on a grid.
    width, best = 0.5 * period, (np.inf, x[0])
    for c in np.arange(x[0], x[-1] + 1e-12, step / 20):
        u = -np.maximum(np.maximum(c - x, x - c - width), 0.0)
        design = np.stack([np.ones_like(u), u], axis=1)
        coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
        rss = np.sum((y - design @ coefficients) ** 2)
        if rss < best[0]:
            best = (rss, c)
    offset, _ = refine(t, data, weights, bright, best[1], omega)
    return refine(t, data, weights, bright, offset, omega)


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
    edges = {}
    for e in read_csv(os.path.join(run, "chop_edges.csv")):
        edges.setdefault(e["point_id"], []).append((float(e["t"]), e["state"] == "1"))
    # Each dwell's window: first to last chop edge, phase reference the middle of its first
    # ON pulse.
    windows = []
    for d in dwells:
        times = [e[0] for e in edges[d["point_id"]]]
        first_on = next(e[0] for e in edges[d["point_id"]] if e[1])
        hz, duty = float(d["chop_hz"]), float(d["duty"])
        windows.append((times[0], times[-1], first_on + duty / hz / 2, 2 * np.pi * hz))
    offset, interval = clock_offset(t, data, weights, mad, windows)
    stages["clock"] = time.perf_counter() - clock

    clock = time.perf_counter()
    amplitudes = np.zeros((len(names), len(dwells)), dtype=complex)
    sigmas = np.zeros((len(names), len(dwells)))
    for k, window in enumerate(windows):
        result = lockin(t, data, weights, window, offset)
        if result is not None:  # too few samples in the window: the dwell stays empty
            amplitudes[:, k], sigmas[:, k] = result[0][:, 0], result[1]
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
    print(
        json.dumps(
            {"total_s": total, "stages": stages, "maps": len(maps), "converged": converged, "clock_offset_s": offset, "clock_interval_s": interval}
        )
    )


if __name__ == "__main__":
    main()
