"""Writes Parquet timestream files in the layouts other writers produce, for the page
decoder's tests (tests/parquet.rs): pyarrow's codecs, dictionary and BYTE_STREAM_SPLIT
encodings, nullable columns, data page v2, many small pages in several row groups, integer
columns, and columns the page decoder leaves to polars (a DELTA_BINARY_PACKED integer column,
an int16 with its logical type) — and one file whose page header was overwritten.

Every value is exactly representable (eighths), so the test recomputes it in Rust:
    value(column k, row i) = ((i * 37 + k * 11) % 1000) / 8 - 60
    t(row i)               = 1780000000 + i / 100
integer columns hold 8 × value (whole numbers), and in the nullable files row i of column k
is null where (i + k) % 17 == 3.

    python3 make_parquet_variants.py OUT_DIR        (pyarrow 26.0.1 made the committed set)
"""

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROWS = 3000
T0 = 1_780_000_000.0


def values(k, rows=ROWS):
    i = np.arange(rows)
    return ((i * 37 + k * 11) % 1000) / 8.0 - 60.0


def table(columns, dtype=pa.float32(), nulls=False):
    arrays = {"t": pa.array(T0 + np.arange(ROWS) / 100.0, pa.float64())}
    for k, name in enumerate(columns):
        v = values(k) if pa.types.is_floating(dtype) else 8 * values(k)
        mask = ((np.arange(ROWS) + k) % 17 == 3) if nulls else None
        arrays[name] = pa.array(v.astype(dtype.to_pandas_dtype()), dtype, mask=mask)
    return pa.table(arrays)


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    channels = ["m0r00c00", "m0r00c01", "m0r01c00"]
    small = dict(row_group_size=1100, data_page_size=1024, write_statistics=False)
    for codec in ["snappy", "gzip", "lz4", "brotli", "zstd", "none"]:
        pq.write_table(table(channels), out / f"codec_{codec}.parquet", compression=codec,
                       use_dictionary=False, **small)
    # Few distinct values: pyarrow's default dictionary encoding keeps them as indices.
    pq.write_table(table(channels), out / "dictionary.parquet", use_dictionary=True, **small)
    pq.write_table(table(channels, pa.float64()), out / "byte_stream_split_f64.parquet",
                   use_dictionary=False, column_encoding={c: "BYTE_STREAM_SPLIT" for c in channels}, **small)
    pq.write_table(table(channels), out / "byte_stream_split_f32.parquet",
                   use_dictionary=False, column_encoding={c: "BYTE_STREAM_SPLIT" for c in channels}, **small)
    pq.write_table(table(channels, nulls=True), out / "nullable.parquet", use_dictionary=False, **small)
    pq.write_table(table(channels, nulls=True), out / "nullable_v2_dictionary.parquet",
                   data_page_version="2.0", use_dictionary=True, **small)
    pq.write_table(table(channels, pa.int32()), out / "int32.parquet", use_dictionary=False, **small)
    pq.write_table(table(channels, pa.int64()), out / "int64_v2.parquet", use_dictionary=False,
                   data_page_version="2.0", **small)
    # Left to polars: a delta-encoded integer column, and an int16 (logical type INT(16)).
    pq.write_table(table(channels, pa.int64()), out / "delta_int64.parquet", use_dictionary=False,
                   column_encoding={c: "DELTA_BINARY_PACKED" for c in channels}, **small)
    pq.write_table(table(channels, pa.int16()), out / "int16.parquet", use_dictionary=False, **small)
    # The first page header of column m0r00c01 in row group 1 overwritten with 0xff bytes.
    original = (out / "codec_none.parquet").read_bytes()
    offset = pq.ParquetFile(out / "codec_none.parquet").metadata.row_group(1).column(2).data_page_offset
    damaged = original[:offset] + b"\xff" * 16 + original[offset + 16:]
    (out / "damaged_page_header.parquet.bad").write_bytes(damaged)


if __name__ == "__main__":
    main(sys.argv[1])
