"""TIME's netCDF archive layout, written with the real writer (netCDF4-python), for
fixtures: the layout of TIME's acquisition writer (main/netcdf_files.py), from the
description in the hotspot issue that introduced the reader. Not used by the tests
themselves (CI has no netCDF4); the files it writes are committed under tests/fixtures/.

write_archive(...) is called by beam_map_truth.py --netcdf DIR; run alone,

  time_netcdf.py hk-only OUTDIR

writes a three-record file whose `time` variable is left unwritten (fill values), so the
sample times must come from `hk_time` (NTP stamps with 1 ms jitter);

  time_netcdf.py no-time OUTDIR

writes two records with neither `time` nor `hk_time` stamps (a start time must be given);

  time_netcdf.py bad-sync OUTDIR

writes two records with the same sync numbers (a header that does not increase);

  time_netcdf.py two-storages OUTDIR

writes two records of both MCEs, every row and column read out, each sample's value telling
where it is (`place_value`): mce0's raw data, headers and on_off flags stored plainly (no
filters, as netCDF4-python writes without zlib), mce1's compressed, so one file holds both
ways of storing records;

  time_netcdf.py unallocated OUTDIR

writes four records of both MCEs (two channels each, mce0 stored plainly, mce1 compressed)
whose raw data the writer never wrote for mce0 in records 1 and 3 and for mce1 in record 2:
HDF5 allocates no chunk for them (mce0's extent even stops at 3 records, as the unlimited
dimension grew with the other variables), and a reader that asks gets the fill value
(9.97e36) back.
"""
import datetime
import math
import os
import random
import sys

import netCDF4
import numpy as np

RAW_ROWS, RAW_COLS, RAW_NUM = 33, 32, 100
# Each frame's header keys in sorted order (17 values per frame, frame-major).
HEADER_KEYS = [
    "_footer_size", "_header_size", "_rc_present", "address0_ctr", "aux_channel", "data_rate",
    "frame_counter", "header_version", "num_rows", "num_rows_reported", "ramp_addr", "ramp_value",
    "row_len", "runfile_id", "status", "sync_box_num", "userfield",
]


def iso(t):
    return datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")


def new_file(path, write_time=True, plain=()):
    nc = netCDF4.Dataset(path, "w", format="NETCDF4_CLASSIC")
    nc.createDimension("t", None)
    for name, size in [("raw_rows", RAW_ROWS), ("raw_cols", RAW_COLS), ("raw_num", RAW_NUM), ("v", 17 * RAW_NUM),
                       ("k", 1), ("hk_tuple", 2), ("hk_num", RAW_NUM), ("time_num", RAW_NUM), ("mode", 2),
                       ("tel_num", 20), ("kms_num", 4), ("hk_data_num", 8), ("status_num", 4), ("string", 64)]:
        nc.createDimension(name, size)
    for mce in (0, 1):
        compressed = mce not in plain
        nc.createVariable("mce%d_raw_data_all" % mce, "f8", ("t", "raw_rows", "raw_cols", "raw_num"),
                          zlib=compressed, shuffle=compressed, complevel=4)
        nc.createVariable("mce%d_header" % mce, "f8", ("t", "v", "k"), zlib=compressed)
        nc.createVariable("mce%d_on_off" % mce, "i4", ("t", "raw_rows", "raw_cols"), zlib=compressed)
    nc.createVariable("hk_time", "f8", ("t", "hk_tuple", "hk_num"))
    nc.createVariable("time", "f8", ("t", "time_num", "mode"))
    nc.createVariable("tel", "f8", ("t", "tel_num"))
    nc.createVariable("kms", "f8", ("t", "kms_num"))
    nc.createVariable("hk_data", "f8", ("t", "hk_data_num"))
    nc.createVariable("status", "f8", ("t", "status_num"))
    for name in ("observer", "datetime", "frames", "datamode", "rc"):
        nc.createVariable(name, "S1", ("string",))
    nc.variables["observer"][:] = netCDF4.stringtoarr("hotspot fixture", 64)
    nc.variables["datamode"][:] = netCDF4.stringtoarr("2", 64)
    nc.variables["rc"][:] = netCDF4.stringtoarr("1", 64)
    nc.variables["frames"][:] = netCDF4.stringtoarr("100", 64)
    return nc


def header_block(first_frame, present, num_rows, row_len, data_rate):
    block = np.zeros((17 * RAW_NUM, 1))
    if not present:
        return block
    for k in range(RAW_NUM):
        values = dict.fromkeys(HEADER_KEYS, 0.0)
        values.update(frame_counter=first_frame + k, sync_box_num=first_frame + k, num_rows=num_rows,
                      num_rows_reported=num_rows, row_len=row_len, data_rate=data_rate, header_version=7,
                      _header_size=43, _footer_size=1, status=1 << 10, _rc_present=1)
        for j, key in enumerate(HEADER_KEYS):
            block[17 * k + j, 0] = values[key]
    return block


def write_record(nc, record, first_frame, values, rows, cols, ctime, rate, rng, write_time=True, write_hk=True):
    """One second: `values[frame][channel]` (None = the record is the all-zero fallback)."""
    raw = np.zeros((RAW_ROWS, RAW_COLS, RAW_NUM))
    on_off = np.zeros((RAW_ROWS, RAW_COLS), dtype="i4")
    present = values is not None
    if present:
        for k, frame_values in enumerate(values):
            for channel, value in enumerate(frame_values):
                raw[channel // cols, channel % cols, k] = value
        on_off[:rows, :cols] = 1
    nc.variables["mce0_raw_data_all"][record] = raw
    nc.variables["mce0_on_off"][record] = on_off
    nc.variables["mce0_header"][record] = header_block(first_frame, present, rows, 100, 1250)
    # The second MCE is not read out in this measurement: its variables stay all zero.
    nc.variables["mce1_raw_data_all"][record] = np.zeros((RAW_ROWS, RAW_COLS, RAW_NUM))
    nc.variables["mce1_on_off"][record] = np.zeros((RAW_ROWS, RAW_COLS), dtype="i4")
    nc.variables["mce1_header"][record] = np.zeros((17 * RAW_NUM, 1))
    sync = np.arange(first_frame, first_frame + RAW_NUM, dtype="f8")
    ntp = ctime + sync / rate + np.array([rng.uniform(-1e-3, 1e-3) for _ in range(RAW_NUM)])
    nc.variables["hk_time"][record] = np.stack([ntp, sync]) if present and write_hk else np.zeros((2, RAW_NUM))
    if write_time:
        utc = ctime + sync / rate
        nc.variables["time"][record] = np.stack([utc, sync], axis=1) if present else np.zeros((RAW_NUM, 2))
    for name, size in (("tel", 20), ("kms", 4), ("hk_data", 8), ("status", 4)):
        nc.variables[name][record] = np.zeros(size)


def write_archive(directory, kept, frames, rows, cols, ctime, rate, drop_record, per_file, seed):
    """The frames of a measurement as raw_mce_<UTC>.nc files of `per_file` records."""
    os.makedirs(directory, exist_ok=True)
    rng = random.Random(seed + 1000)
    by_frame = dict(kept)
    records = frames // RAW_NUM
    nc = None
    for record in range(records):
        if record % per_file == 0:
            if nc is not None:
                nc.close()
            nc = new_file(os.path.join(directory, "raw_mce_%s.nc" % iso(ctime + record)))
            nc.variables["datetime"][:] = netCDF4.stringtoarr(iso(ctime + record), 64)
        first = record * RAW_NUM
        values = None if record == drop_record else [by_frame[first + k] for k in range(RAW_NUM)]
        write_record(nc, record % per_file, first, values, rows, cols, ctime, rate, rng)
    nc.close()


def small_file(directory, seed, records, first_frame, values, **flags):
    """A few records of two channels: `first_frame(record)` and `values(first)` give each
    record's first sync number and its frames' values; `flags` go to write_record."""
    os.makedirs(directory, exist_ok=True)
    ctime, rate, rng = 1780000000.0, 100.0, random.Random(seed)
    nc = new_file(os.path.join(directory, "raw_mce_%s.nc" % iso(ctime)))
    for record in range(records):
        first = first_frame(record)
        write_record(nc, record, first, values(first), 1, 2, ctime, rate, rng, **flags)
    nc.close()


def hk_only(directory):
    """Three records whose times only hk_time gives."""
    small_file(directory, 5, 3, lambda r: 500 + r * RAW_NUM,
               lambda first: [[math.sin(0.1 * (first + k)) * 1000.0, 7.0] for k in range(RAW_NUM)], write_time=False)


def no_time(directory):
    """Two records with neither `time` nor `hk_time` stamps: a start time must be given."""
    small_file(directory, 7, 2, lambda r: 900 + r * RAW_NUM, lambda first: [[float(k), 2.0] for k in range(RAW_NUM)],
               write_time=False, write_hk=False)


def bad_sync(directory):
    """Two records whose sync numbers repeat: a header that does not increase."""
    small_file(directory, 6, 2, lambda r: 700, lambda first: [[float(k), 1.0] for k in range(RAW_NUM)])


def place_value(mce, record, row, col, k):
    """A value exact in f32 that names its MCE, record, row, column and frame."""
    return mce * 100000.0 + record * 20000.0 + (row * RAW_COLS + col) * 8.0 + k / 16.0


def two_storages(directory):
    """Two records of both MCEs, all 33 x 32 channels, mce0 stored plainly, mce1 compressed."""
    os.makedirs(directory, exist_ok=True)
    ctime, rate = 1780000000.0, 100.0
    nc = new_file(os.path.join(directory, "raw_mce_%s.nc" % iso(ctime)), plain=(0,))
    nc.variables["datetime"][:] = netCDF4.stringtoarr(iso(ctime), 64)
    row, col, k = np.meshgrid(np.arange(RAW_ROWS), np.arange(RAW_COLS), np.arange(RAW_NUM), indexing="ij")
    for record in range(2):
        first = 300 + record * RAW_NUM
        for mce in (0, 1):
            nc.variables["mce%d_raw_data_all" % mce][record] = place_value(mce, record, row, col, k)
            # Non-zero flags that differ by place and record, so a misread chunk shows.
            flags = 1 + (row[:, :, 0] * RAW_COLS + col[:, :, 0]) + 5000 * record + 20000 * mce
            nc.variables["mce%d_on_off" % mce][record] = flags.astype("i4")
            nc.variables["mce%d_header" % mce][record] = header_block(first, True, RAW_ROWS, 100, 1250)
        sync = np.arange(first, first + RAW_NUM, dtype="f8")
        nc.variables["hk_time"][record] = np.stack([ctime + sync / rate, sync])
        nc.variables["time"][record] = np.stack([ctime + sync / rate, sync], axis=1)
        for name, size in (("tel", 20), ("kms", 4), ("hk_data", 8), ("status", 4)):
            nc.variables[name][record] = np.zeros(size)
    nc.close()


def unallocated(directory):
    """Four records of two MCEs; records 1 and 3 lack mce0's raw data chunk, record 2 mce1's."""
    os.makedirs(directory, exist_ok=True)
    ctime, rate = 1780000000.0, 100.0
    nc = new_file(os.path.join(directory, "raw_mce_%s.nc" % iso(ctime)), plain=(0,))
    nc.variables["datetime"][:] = netCDF4.stringtoarr(iso(ctime), 64)
    row, col, k = np.meshgrid(np.arange(RAW_ROWS), np.arange(RAW_COLS), np.arange(RAW_NUM), indexing="ij")
    on_off = np.zeros((RAW_ROWS, RAW_COLS), dtype="i4")
    on_off[0, :2] = 1
    skipped = {(0, 1), (1, 2), (0, 3)}
    for record in range(4):
        first = 300 + record * RAW_NUM
        for mce in (0, 1):
            if (mce, record) not in skipped:
                # Values only where on_off reports (the rest zero, as a real MCE leaves it).
                values = np.where((row == 0) & (col < 2), place_value(mce, record, row, col, k), 0.0)
                nc.variables["mce%d_raw_data_all" % mce][record] = values
            nc.variables["mce%d_on_off" % mce][record] = on_off
            nc.variables["mce%d_header" % mce][record] = header_block(first, True, 1, 100, 1250)
        sync = np.arange(first, first + RAW_NUM, dtype="f8")
        nc.variables["hk_time"][record] = np.stack([ctime + sync / rate, sync])
        nc.variables["time"][record] = np.stack([ctime + sync / rate, sync], axis=1)
        for name, size in (("tel", 20), ("kms", 4), ("hk_data", 8), ("status", 4)):
            nc.variables[name][record] = np.zeros(size)
    nc.close()


if __name__ == "__main__":
    if sys.argv[1:2] == ["hk-only"]:
        hk_only(sys.argv[2])
    elif sys.argv[1:2] == ["no-time"]:
        no_time(sys.argv[2])
    elif sys.argv[1:2] == ["bad-sync"]:
        bad_sync(sys.argv[2])
    elif sys.argv[1:2] == ["two-storages"]:
        two_storages(sys.argv[2])
    elif sys.argv[1:2] == ["unallocated"]:
        unallocated(sys.argv[2])
    else:
        sys.exit(__doc__)
