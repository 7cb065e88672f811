#!/usr/bin/env python3
"""The paper's simple heading fit, as a reference estimator: scipy's Powell method on the sum of
|wrapped AOP residual| over the units in the FOV, improved-Berry model (Li et al. 2023, eq. 15),
started at the truth.

The AOP is measured per unit from the raw mosaic with each channel interpolated to the unit's
centre (0.75 own pixel + 0.25 the diagonal neighbour's), so that the comparison is of the two
estimators on the same measurement. Uses the sky model of render_sky.py.

Usage: l1_fit.py FRAMES_DIR BINNING FOV_DEG NAME... ; prints one JSON object per frame with the
fitted sun bearing δ (degrees).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).parent))
import render_sky as R  # noqa: E402


def read_pgm(path):
    data = Path(path).read_bytes()
    parts = data.split(maxsplit=4)
    w, h, maxval = int(parts[1]), int(parts[2]), int(parts[3])
    raw = parts[4]
    dt = np.uint8 if maxval < 256 else ">u2"
    return np.frombuffer(raw, dtype=dt, count=w * h).reshape(h, w).astype(np.float64), maxval


def measure(img, maxval, binning, fov_deg):
    w, h, f, cx, cy = R.lens(binning)
    c = img / maxval
    # Per position (dy, dx) of the 2×2 block, interpolated to the unit centre.
    def chan(dy, dx):
        own = c[dy::2, dx::2]
        sy, sx = (1 if dy == 0 else -1), (1 if dx == 0 else -1)
        nb = np.roll(np.roll(own, -sy, 0), -sx, 1)
        return 0.75 * own + 0.25 * nb
    i90, i45, i135, i0 = chan(0, 0), chan(0, 1), chan(1, 0), chan(1, 1)
    sat = np.maximum.reduce([c[0::2, 0::2], c[0::2, 1::2], c[1::2, 0::2], c[1::2, 1::2]]) >= 1
    s0 = 0.5 * (i0 + i45 + i90 + i135)
    s1, s2 = i0 - i90, i45 - i135
    rows, cols = np.mgrid[0 : h // 2, 0 : w // 2]
    u, v = 2 * cols + 0.5, 2 * rows + 0.5
    th = np.hypot(u - cx, v - cy) / f
    ph = np.arctan2(v - cy, u - cx)
    dop = np.hypot(s1, s2) / np.maximum(s0, 1e-12)
    keep = (th <= math.radians(fov_deg / 2)) & ~sat & (s0 > 0.01) & (dop > 0.02)
    keep[0, :] = keep[-1, :] = keep[:, 0] = keep[:, -1] = False
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)[keep]
    # The camera reports ψ_pol; ψ_C = −ψ_pol (DESIGN.md §4).
    psi_c = -0.5 * np.arctan2(s2, s1)[keep]
    return d, psi_c


def main():
    frames, binning, fov = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    truth = json.loads((frames / "truth.json").read_text())
    for name in sys.argv[4:]:
        t = truth[name]
        img, maxval = read_pgm(frames / f"{name}.pgm")
        d, psi_m = measure(img, maxval, binning, fov)
        spec = t.get("spec", {})

        def cost(x):
            bearing, el, a, k1, k2 = x
            s = R.sun_vector(bearing, el, 0.0)
            psi, _ = R.berry(d, s, a, k1, k2, 1.0)
            return np.abs(np.angle(np.exp(2j * (psi - psi_m))) / 2).sum()

        x0 = [t["sun_bearing_deg"], t["sun_elevation_deg"], spec.get("A", 0.2), spec.get("k1", 1.0), spec.get("k2", 1.0)]
        res = minimize(cost, x0, method="Powell", options={"xtol": 1e-5, "ftol": 1e-10, "maxfev": 20000})
        print(json.dumps({"name": name, "sun_bearing_deg": float(res.x[0]) % 360.0}))


if __name__ == "__main__":
    main()
