#!/usr/bin/env python3
"""Load .npy files with numpy and print one JSON object per file (one per line):

{"path", "version", "descr", "fortran_order", "shape", "data_offset", "header_as_numpy",
 "bits"}

version, descr, fortran_order and shape come from numpy's own header parser; data_offset is
where the data starts (the format requires a multiple of 64); header_as_numpy says whether the
bytes before the data equal those np.save writes for the loaded array; bits are the values in
C order as the unsigned integers of their IEEE 754 bit patterns, so that -0.0 and NaN compare
exactly. Exits 1 with a message for a file numpy refuses or whose data is not exactly the
header's shape."""

import io
import json
import sys

import numpy as np
from numpy.lib import format as npformat


def describe(path):
    with open(path, "rb") as f:
        version = npformat.read_magic(f)
        if version == (1, 0):
            shape, fortran_order, dtype = npformat.read_array_header_1_0(f)
        else:
            shape, fortran_order, dtype = npformat.read_array_header_2_0(f)
        data_offset = f.tell()
        f.seek(0)
        raw = f.read()
    arr = np.load(path, allow_pickle=False)
    expected = data_offset + arr.size * arr.dtype.itemsize
    if len(raw) != expected:
        raise ValueError(f"{len(raw)} bytes, the header says {expected}")
    ours = io.BytesIO()
    np.save(ours, arr)
    written = ours.getvalue()
    header_as_numpy = written[: len(written) - arr.nbytes] == raw[:data_offset]
    bits = None
    if arr.dtype == np.dtype("<f8"):
        bits = np.ascontiguousarray(arr).reshape(-1).view(np.dtype("<u8")).tolist()
    return {
        "path": path,
        "version": list(version),
        "descr": dtype.str,
        "fortran_order": bool(fortran_order),
        "shape": list(shape),
        "data_offset": data_offset,
        "header_as_numpy": bool(header_as_numpy),
        "bits": bits,
    }


def main():
    for path in sys.argv[1:]:
        try:
            out = describe(path)
        except Exception as e:  # numpy's refusal, named
            print(f"numpy refused {path}: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
