"""A full-size mirror in TIME's netCDF archive layout for the reduction benchmark, written
with netCDF4-python and numpy (run by `cargo bench --bench reduction` only where both are
installed; never by the tests).

usage: time_archive.py RUNDIR CHANNELS_CSV BEAMS_CSV OUTDIR [--t0 T] [--records-per-file N]

Both MCEs (1056 rows x columns each), 100 Hz, one record per second, a new file every 100
records; white noise of unit sigma on every channel, plus each mapped channel's feed beam
(an elliptical Gaussian of the beams table, at 5 sigma per sample at its peak) chopped by
the run's emitter edges at the dwell positions. Sample times: t0 + sync / 100.
"""
import csv
import datetime
import math
import os
import sys

import netCDF4
import numpy as np

RAW_ROWS, RAW_COLS, RAW_NUM = 33, 32, 100
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
AMPLITUDE = 5.0


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def response(beam, x, y):
    dx, dy = x - float(beam["x0_m"]), y - float(beam["y0_m"])
    theta = float(beam["theta_rad"])
    along = dx * math.cos(theta) + dy * math.sin(theta)
    across = -dx * math.sin(theta) + dy * math.cos(theta)
    sa, sb = float(beam["fwhm_major_m"]) / FWHM_PER_SIGMA, float(beam["fwhm_minor_m"]) / FWHM_PER_SIGMA
    return math.exp(-0.5 * ((along / sa) ** 2 + (across / sb) ** 2))


def main():
    run, channels_csv, beams_csv, out = sys.argv[1:5]
    args = sys.argv[5:]
    t0 = float(args[args.index("--t0") + 1]) if "--t0" in args else 1780000000.0
    per_file = int(args[args.index("--records-per-file") + 1]) if "--records-per-file" in args else 100
    os.makedirs(out, exist_ok=True)
    dwells = read_csv(os.path.join(run, "dwells.csv"))
    edges = read_csv(os.path.join(run, "chop_edges.csv"))
    beams = {int(b["feed"]): b for b in read_csv(beams_csv)}
    on = np.array([float(e["t"]) for e in edges if e["state"] == "1"])
    off = np.array([float(e["t"]) for e in edges if e["state"] == "0"])
    # OFF edges after each ON: the flash ends.
    ends = off[np.searchsorted(off, on)]
    starts = np.array([float(d["t_start"]) for d in dwells])
    # Response of every feed at every dwell.
    feeds = sorted(beams)
    resp = np.array([[response(beams[f], float(d["x_m"]), float(d["y_m"])) for f in feeds] for d in dwells])
    feed_index = {f: k for k, f in enumerate(feeds)}
    # Per MCE: for every raw (row, col), the feed index of its mapped channel or -1.
    feed_of = -np.ones((2, RAW_ROWS, RAW_COLS), dtype=int)
    for c in read_csv(channels_csv):
        if c["good"] == "1" and int(c["feed"]) in feed_index:
            feed_of[int(c["mce"]), int(c["mux_row"]), int(c["mux_col"])] = feed_index[int(c["feed"])]
    t_end = float(dwells[-1]["t_end"]) + 3.0
    records = int(math.ceil((t_end - t0) * 100 / RAW_NUM))
    rng = np.random.default_rng(7)
    nc = None
    for record in range(records):
        if record % per_file == 0:
            if nc is not None:
                nc.close()
            name = datetime.datetime.fromtimestamp(t0 + record, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
            nc = netCDF4.Dataset(os.path.join(out, "raw_mce_%s.nc" % name), "w", format="NETCDF4_CLASSIC")
            nc.createDimension("t", None)
            for dim, size in [("raw_rows", RAW_ROWS), ("raw_cols", RAW_COLS), ("raw_num", RAW_NUM), ("v", 1700),
                              ("k", 1), ("hk_tuple", 2), ("hk_num", RAW_NUM), ("time_num", RAW_NUM), ("mode", 2)]:
                nc.createDimension(dim, size)
            for m in (0, 1):
                nc.createVariable("mce%d_raw_data_all" % m, "f8", ("t", "raw_rows", "raw_cols", "raw_num"))
                nc.createVariable("mce%d_header" % m, "f8", ("t", "v", "k"))
                nc.createVariable("mce%d_on_off" % m, "i4", ("t", "raw_rows", "raw_cols"))
            nc.createVariable("hk_time", "f8", ("t", "hk_tuple", "hk_num"))
            nc.createVariable("time", "f8", ("t", "time_num", "mode"))
        local = record % per_file
        sync = np.arange(record * RAW_NUM, (record + 1) * RAW_NUM, dtype="f8")
        t = t0 + sync / 100.0
        # Fraction of each 10 ms sample the source is on (samples integrate the 10 ms before).
        lit = np.zeros(RAW_NUM)
        k = np.searchsorted(ends, t - 0.01)
        for j in range(RAW_NUM):
            a, b = t[j] - 0.01, t[j]
            i = k[j]
            while i < len(on) and on[i] < b:
                lit[j] += max(0.0, min(b, ends[i]) - max(a, on[i])) / 0.01
                i += 1
        dwell = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(dwells) - 1)
        header = np.zeros((1700, 1))
        for j in range(RAW_NUM):
            header[17 * j + 6, 0] = sync[j]
            header[17 * j + 15, 0] = sync[j]
            header[17 * j + 8, 0] = RAW_ROWS
        for m in (0, 1):
            raw = rng.standard_normal((RAW_ROWS, RAW_COLS, RAW_NUM))
            mapped = feed_of[m] >= 0
            signal = AMPLITUDE * resp[dwell][:, np.maximum(feed_of[m], 0)] * lit[:, None, None]  # (num, rows, cols)
            raw += np.where(mapped[None], signal, 0.0).transpose(1, 2, 0)
            nc.variables["mce%d_raw_data_all" % m][local] = raw
            nc.variables["mce%d_header" % m][local] = header
            nc.variables["mce%d_on_off" % m][local] = np.ones((RAW_ROWS, RAW_COLS), dtype="i4")
        nc.variables["hk_time"][local] = np.stack([t, sync])
        nc.variables["time"][local] = np.stack([t, sync], axis=1)
    nc.close()


if __name__ == "__main__":
    main()
