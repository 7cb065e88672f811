#!/usr/bin/env python3
"""An independent renderer of raw PHX050S-P frames, for testing skycompass against skies it did
not make.

Written from the physics and the conventions of DESIGN.md, not from the engine's code: every raw
pixel is rendered at its own view direction (so the four polarizers of a unit see four slightly
different directions, as on the real sensor), with Poisson shot noise, Gaussian read noise and
the frame's quantisation. Sky models:

- ``rayleigh``: single scattering, E ∝ d × s, DOP = dop_max·sin²γ/(1 + cos²γ);
- ``improved-berry``: the four-singularity field of DESIGN.md §3 (free A, k1, k2);
- ``two-scale-berry``: an improved-Berry sky whose Brewster point lies at its own distance below
  the sun (``A_below``), as in real skies, where Berry's model has one A for both;
- ``twisted-berry``: an improved-Berry sky whose neutral points are turned off the solar meridian
  (``twist_deg``: an asymmetric aerosol layer);
- ``pan`` and ``queen``: pyskylumos's Pan et al. (2023) and QuEEN models, with its CIE radiance.

Radiance is the CIE standard clear sky (type 12) with the sun disc saturating, or, with
``"sun_disc": {...}``, the disc as a lens shows it: glare, a capped aureole and blooming.

Clouds (``"clouds": {"cover", "scale_deg", "tau", "albedo", "seed"}``): a layer at height H,
fixed in the world, whose vertical optical depth is a random field with a cloud-like power
spectrum (spectral amplitude e^(−(k/3k0)²)/(k² + k0²), k0 = 1/(2H·tan scale_deg): clouds
and gaps about ``scale_deg`` across at the zenith), thresholded so that
``cover`` of the layer within 45° of the zenith is cloud, with soft edges up to ``tau``. Along a
line of sight at zenith angle θ the clear sky behind is seen through e^(−τ/cos θ) with its
polarization; the cloud adds its own unpolarized light, ``albedo`` times the clear zenith's
radiance times (1 − e^(−τ/cos θ)), brighter toward the sun (a forward-scattering lobe); the
sun's disc dims by its own line of sight's transmittance. ``cover`` 1 is an overcast layer of
depth ``tau``. The truth gains ``cloud_fov_fraction``: the share of the 88° FOV's pixels behind
cloud of optical depth above 0.1.

Lenses: the PHX050S-P fisheye binned by ``binning`` (equidistant), or, with ``"lens":
{"model": "pinhole", "width", "height", "fx", "fy", "cx", "cy"}``, an ideal pinhole camera of
any size. A polarizer error common to the sensor (``"polarizer": {"gain": [g0, g45, g90, g135],
"angle_offset_deg": [...]}``) is applied from the physics: each micro-polarizer passes, by
Malus's law, g·(I/2)·(1 + p·cos 2(ψ − α − Δα)) for its own gain g and true angle α + Δα; with
``"gain_radial"`` and ``"angle_radial_deg"`` (per channel) the gain and angle vary smoothly over
the sensor as g·(1 + c·r²) and α + Δα + c·r², r the unit centre's distance from the image
centre over half the diagonal (vignetting-like). An uncalibrated sensor's errors, pixel by pixel
(``"pixel_errors": {"seed", "gain", "offset", "angle_deg"}``): every pixel draws, once for the
seed, its own gain 1 + U(−gain, gain) (photo-response non-uniformity), its own polarizer angle
error U(−angle_deg, angle_deg) and its own dark offset U(−offset, offset) of full scale (dark-
signal non-uniformity, added to the exposed signal after its shot noise, before the read-out's
rounding and clipping).

For the Berry family the script also computes the Cramér–Rao bound of the sun bearing from the
per-pixel Fisher information of its own noise model, with each unit's intensity and DOP as
nuisance parameters (an estimator that fits the AOP only), over the units in the FOV.

Usage: render_sky.py SPEC.json OUTDIR. SPEC holds {"frames": [{...}, ...]}, see `FrameSpec`.
Writes OUTDIR/NAME.pgm for every frame and OUTDIR/truth.json with, per frame, the true sun
bearing relative to forward (δ = α☉ − H, DESIGN.md §1), the heading and, where computed, the
bound.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

FULL_W, FULL_H = 2448, 2048
F_FULL = 1.8e-3 / 3.45e-6  # equidistant focal length, raw pixels
LENS_LIMIT_DEG = 92.5
SUN_RADIUS_DEG = 2.5


def lens(binning):
    """Sensor size and equidistant intrinsics of the PHX050S-P binned by `binning`."""
    w, h = FULL_W // binning // 2 * 2, FULL_H // binning // 2 * 2
    c = lambda x: (x + 0.5) / binning - 0.5  # noqa: E731
    return w, h, F_FULL / binning, c(1223.5), c(1023.5)


def pixel_directions(w, h, f, cx, cy, per_unit=False):
    """Unit view directions (camera frame: x along u, y along v, z up) of every raw pixel (or,
    with `per_unit`, of the centre of the pixel's polarization unit: an idealised sensor)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    if per_unit:
        v, u = v // 2 * 2 + 0.5, u // 2 * 2 + 0.5
    du, dv = u - cx, v - cy
    r = np.hypot(du, dv)
    theta = r / f
    phi = np.arctan2(dv, du)
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1), theta


def sun_vector(sun_az_deg, sun_el_deg, heading_deg):
    """Sun direction in the level camera frame (DESIGN.md §1)."""
    d = math.radians(sun_az_deg - heading_deg)
    b = math.radians(sun_el_deg)
    return np.array([-math.cos(b) * math.sin(d), -math.cos(b) * math.cos(d), math.sin(b)])


def stereo(d):
    return (d[..., 0] + 1j * d[..., 1]) / (1.0 + d[..., 2])


def rayleigh(d, s, dop_max):
    """E-vector angle in the camera frame (from +x toward +y) and DOP of single scattering."""
    e = np.cross(d, s)
    # Local meridian basis at d: e_theta (away from the zenith) and e_phi.
    phi, e_t, e_p = meridian_basis(d)
    a = np.arctan2((e * e_p).sum(-1), (e * e_t).sum(-1))
    cg = np.clip((d * s).sum(-1), -1, 1)
    dop = dop_max * (1 - cg**2) / (1 + cg**2)
    return phi + a, dop


def berry(d, s, a, k1, k2, dop_max, twist_deg=0.0, a_below=None):
    """E-vector angle (ζ-plane = image angle for a symmetric lens) and DOP of the improved
    Berry sky, DESIGN.md §3 as printed (with the positive normalisation). `twist_deg` turns the
    Babinet and Brewster points about the zenith off the solar meridian by ± that angle;
    `a_below` puts the Brewster point at its own distance 2·atan(a_below) below the sun (as
    real skies do) instead of Berry's one A for both."""
    z = stereo(d)
    zs = complex(s[0], s[1]) / (1 + s[2])
    rho, chi = abs(zs), math.atan2(zs.imag, zs.real)
    t = math.radians(twist_deg)
    b = a if a_below is None else a_below
    z1 = np.exp(1j * (chi + t)) * (rho + a) / (1 - a * rho)
    z2 = np.exp(1j * (chi - t)) * (rho - b) / (1 + b * rho)
    z3 = -k1 / np.conj(z1)
    z4 = -k2 / np.conj(z2)
    num = (z - z1) * (z - z2) * (z - z3) * (z - z4)
    wf = -4 * np.exp(-2j * chi) * num / ((1 + abs(z) ** 2) ** 2 * abs(z1 - z3) * abs(z2 - z4))
    return 0.5 * np.angle(wf), dop_max * np.clip(abs(wf), 0, 1)


def cloud_depth(c, dirs, heading_deg):
    """Vertical optical depth of the cloud layer `c` (see the module's doc) along camera-frame
    directions `dirs` of a camera at `heading_deg`; 0 below the horizon."""
    rng = np.random.default_rng(int(c.get("seed", 1)))
    cover = float(c.get("cover", 0.5))
    tau = float(c.get("tau", 5.0))
    n, extent = 1024, 12.0  # grid cells, and the half-width of the layer in units of H
    if cover >= 1.0:
        return np.where(dirs[..., 2] > 0.0, tau, 0.0)
    k = np.fft.fftfreq(n, d=2.0 * extent / n)
    kk = np.hypot(k[:, None], k[None, :])
    # A cloud and a gap of `scale_deg` each at the zenith: one cycle.
    k0 = 1.0 / (2.0 * math.tan(math.radians(float(c.get("scale_deg", 15.0)))))
    # Power ∝ k^−4 above k0, cut off smoothly at 3·k0: ragged, not grainy, edges.
    amp = np.exp(-((kk / (3.0 * k0)) ** 2)) / (kk**2 + k0**2)
    noise = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
    field = np.real(np.fft.ifft2(amp * noise))
    xs = (np.arange(n) + 0.5) / n * 2.0 * extent - extent
    near = np.hypot(xs[:, None], xs[None, :]) <= 1.0  # within 45° of the zenith
    thr = np.quantile(field[near], 1.0 - cover) if cover > 0.0 else np.inf
    depth = tau * np.clip((field - thr) / (0.3 * field[near].std()), 0.0, 1.0)
    # Where each line of sight meets the layer (east, north, in units of H).
    az, alt = world_az_alt(dirs, heading_deg)
    up = np.clip(np.sin(np.radians(alt)), 1e-6, 1.0)
    t = np.cos(np.radians(alt)) / up
    east = t * np.sin(np.radians(az))
    north = t * np.cos(np.radians(az))
    # Bilinear in the grid (rows north, columns east).
    fi = np.clip((north + extent) / (2.0 * extent) * n - 0.5, 0.0, n - 1.001)
    fj = np.clip((east + extent) / (2.0 * extent) * n - 0.5, 0.0, n - 1.001)
    i0, j0 = fi.astype(int), fj.astype(int)
    a, b = fi - i0, fj - j0
    d = (
        depth[i0, j0] * (1 - a) * (1 - b)
        + depth[i0 + 1, j0] * a * (1 - b)
        + depth[i0, j0 + 1] * (1 - a) * b
        + depth[i0 + 1, j0 + 1] * a * b
    )
    return np.where(dirs[..., 2] > 0.0, d, 0.0)


def cloud_light(c, dirs, s, tau_v):
    """The cloud's transmittance of the sky behind and its own radiance (relative to the clear
    zenith) along `dirs`, for vertical optical depth `tau_v` and the sun at `s`."""
    mu = np.clip(dirs[..., 2], 0.05, 1.0)
    trans = np.exp(-tau_v / mu)
    gamma = np.arccos(np.clip((dirs * s).sum(-1), -1.0, 1.0))
    lobe = 1.0 + 3.0 * np.exp(-gamma / math.radians(15.0))
    return trans, float(c.get("albedo", 1.6)) * (1.0 - trans) * lobe


def cie_clear(d, s):
    """CIE standard clear sky (type 12) relative to the zenith."""
    cz = np.clip(d[..., 2], 1e-3, 1)
    cg = np.clip((d * s).sum(-1), -1, 1)
    g = np.arccos(cg)
    zs = math.acos(min(max(s[2], -1), 1))
    grad = lambda c: 1 - np.exp(-0.32 / c)  # noqa: E731
    ind = lambda x, c: 1 + 10 * (np.exp(-3 * x) - math.exp(-3 * math.pi / 2)) + 0.45 * c**2  # noqa: E731
    return ind(g, cg) * grad(cz) / (ind(zs, math.cos(zs)) * grad(1.0))


def world_az_alt(d, heading_deg):
    """World azimuth (clockwise from north) and altitude of camera-frame directions."""
    alt = np.degrees(np.arcsin(np.clip(d[..., 2], -1, 1)))
    az = heading_deg + np.degrees(np.arctan2(-d[..., 0], -d[..., 1]))
    return np.mod(az, 360.0), alt


def pyskylumos_sky(kind, d, sun_az, sun_el, heading, dop_max):
    """AOP (camera frame) and DOP of pyskylumos's Pan or QuEEN model and its CIE radiance.

    pyskylumos's fixed world chart is turned into the camera frame by the transform that makes
    its own Rayleigh model agree with `rayleigh` above (checked to 1e-6 rad)."""
    import warnings

    from astropy.coordinates import AltAz, EarthLocation, SkyCoord
    from astropy.time import Time
    from astropy import units as u
    from pyskylumos.sky_models.Pan import Pan
    from pyskylumos.sky_models.QuEEN import QuEEN
    from pyskylumos.sky_models.Rayleigh import Rayleigh

    warnings.simplefilter("ignore")
    up = d[..., 2] > 0.02
    az, alt = world_az_alt(d[up], heading)
    az2, alt2 = az[None, :], alt[None, :]
    t = Time("2026-06-21T10:00:00")
    loc = EarthLocation(lat=45 * u.deg, lon=7 * u.deg)
    sun = SkyCoord(az=sun_az * u.deg, alt=sun_el * u.deg, frame=AltAz(obstime=t, location=loc))
    s = sun_vector(sun_az, sun_el, heading)

    def chart_to_camera(aop_chart):
        # ψ_C = (H − 90°) − ψ_chart or (H − 90°) + ψ_chart, whichever matches physics.
        return math.radians(heading - 90.0) - aop_chart

    ray = Rayleigh(t, loc, alt2, az2)
    out = ray.simulate_sky(cie_sky_type=12, sun_position=sun)
    ref, _ = rayleigh(d[up], s, 1.0)
    diff = np.angle(np.exp(2j * (chart_to_camera(np.asarray(out[1]).ravel()) - ref))) / 2
    if np.nanmax(abs(diff)) > 1e-6:
        raise SystemExit(f"pyskylumos world chart does not match physics: {np.nanmax(abs(diff))}")

    if kind == "pan":
        model = Pan(t, loc, az2, alt2, out_of_range="ignore")
    else:
        model = QuEEN(t, loc, az2, alt2, dop_max=dop_max, out_of_range="ignore")
    res = model.simulate_sky(cie_sky_type=12, sun_position=sun)
    dop_v, aop_v, rad_v = (np.asarray(res[i]).ravel() for i in range(3))
    if kind == "pan":
        aop_v = aop_v + np.radians(az)  # local meridian → world chart (pyskylumos docs)
        dop_v = dop_v * dop_max
    psi = np.zeros(d.shape[:-1])
    dop = np.zeros(d.shape[:-1])
    rad = np.zeros(d.shape[:-1])
    psi[up] = chart_to_camera(aop_v)
    dop[up] = np.nan_to_num(np.clip(dop_v, 0, 1))
    zen = ray.simulate_sky(cie_sky_type=12, sun_position=sun)  # radiance scale at the zenith
    rad[up] = np.nan_to_num(rad_v)
    zenith = float(np.nanmax(np.asarray(zen[2]).ravel()[np.argmax(alt)]))
    return psi, dop, rad / max(zenith, 1e-12)


def unit_fisher_psi(i, p, psi, a, b, max_code):
    """Fisher information on ψ of one unit (per unit arrays), with its intensity I and DOP p as
    nuisance parameters, for pixel variance a·μ + b (full scale)."""
    alphas = np.radians([0.0, 45.0, 90.0, 135.0])
    g = np.zeros(psi.shape + (4, 3))
    var = np.zeros(psi.shape + (4,))
    for k, al in enumerate(alphas):
        c, s = np.cos(2 * psi - 2 * al), np.sin(2 * psi - 2 * al)
        mu = 0.5 * i * (1 + p * c)
        g[..., k, 0] = 0.5 * (1 + p * c)
        g[..., k, 1] = 0.5 * i * c
        g[..., k, 2] = -i * p * s
        var[..., k] = a * mu + b
    f = np.einsum("...ki,...kj,...k->...ij", g, g, 1 / var)
    fnn = f[..., :2, :2]
    fnp = f[..., :2, 2]
    sol = np.linalg.solve(fnn, fnp[..., None])[..., 0]
    return f[..., 2, 2] - (fnp * sol).sum(-1)


def astropy_sun(time, lat, lon):
    """The sun's azimuth and elevation (degrees, no refraction) from astropy's ephemeris."""
    from astropy.coordinates import AltAz, EarthLocation, get_sun
    from astropy.time import Time
    from astropy import units as u

    t = Time(time)
    frame = AltAz(obstime=t, location=EarthLocation(lat=lat * u.deg, lon=lon * u.deg))
    sun = get_sun(t).transform_to(frame)
    return float(sun.az.deg), float(sun.alt.deg)


def tilt_matrix(pitch_deg, roll_deg):
    """Camera → level rotation: pitched about the camera's x axis, rolled about its y axis."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    ry = np.array([[math.cos(r), 0, math.sin(r)], [0, 1, 0], [-math.sin(r), 0, math.cos(r)]])
    return ry @ rx


def meridian_basis(d):
    phi = np.arctan2(d[..., 1], d[..., 0])
    theta = np.arccos(np.clip(d[..., 2], -1, 1))
    e_t = np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), -np.sin(theta)], -1)
    e_p = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)
    return phi, e_t, e_p


def transport(psi_level, d_level, rot):
    """An E-vector angle at level-frame directions, as seen by the camera (level = rot·camera)."""
    phi, e_t, e_p = meridian_basis(d_level)
    a = psi_level - phi
    e = np.cos(a)[..., None] * e_t + np.sin(a)[..., None] * e_p
    e_c = e @ rot  # rotᵀ·e for row vectors
    d_c = d_level @ rot
    phi_c, et_c, ep_c = meridian_basis(d_c)
    return phi_c + np.arctan2((e_c * ep_c).sum(-1), (e_c * et_c).sum(-1))


_MEAN_CACHE = {}


def render(spec):
    key = json.dumps({k: v for k, v in spec.items() if k not in ("name", "seed")}, sort_keys=True)
    if key not in _MEAN_CACHE:
        _MEAN_CACHE.clear()
        _MEAN_CACHE[key] = render_mean(spec)
    mean, max_code, out, offset = _MEAN_CACHE[key]
    fw = float(spec.get("full_well_e", 10500.0))
    read = float(spec.get("read_noise_e", 2.5))
    rng = np.random.default_rng(int(spec.get("seed", 1)))
    electrons = rng.poisson(np.clip(mean, 0, 2.0) * fw) + rng.normal(0, read, mean.shape)
    if offset is not None:
        electrons = electrons + offset * fw
    codes = np.clip(np.round(electrons / fw * max_code), 0, max_code).astype(np.uint16)
    if spec.get("mirror_x"):
        codes = codes[:, ::-1]
    return codes, max_code, dict(out)


def radial2(w, h):
    """Per raw pixel, the squared distance of its polarization unit's centre from the image
    centre over half the image diagonal (the smooth polarizer maps' coordinate)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uc, vc = u // 2 * 2 + 0.5, v // 2 * 2 + 0.5
    half = 0.5 * math.hypot(w, h)
    return ((uc - 0.5 * (w - 1)) ** 2 + (vc - 0.5 * (h - 1)) ** 2) / (half * half)


def pinhole_directions(w, h, fx, fy, cx, cy):
    """Unit view directions of every raw pixel of an ideal pinhole camera (z the optical axis)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d, np.arccos(np.clip(d[..., 2], -1, 1))


def bloom(mean, fraction, up_share):
    """Charge above full scale overflows along each column past its saturated run: `fraction`
    saturated pixels per full well of excess, `up_share` of them toward row 0."""
    mean = mean.copy()
    h = mean.shape[0]
    for x in np.nonzero((mean > 1.0).any(axis=0))[0]:
        col = mean[:, x]
        over = np.nonzero(col > 1.0)[0]
        spill = fraction * (col[over] - 1.0).sum()
        for amount, start, step in ((spill * up_share, over.min() - 1, -1),
                                    (spill * (1.0 - up_share), over.max() + 1, 1)):
            y = start
            while amount > 0.0 and 0 <= y < h and col[y] > 0.0:
                if amount >= 1.0:
                    col[y] = max(col[y], 1.01)
                    amount -= 1.0
                else:
                    col[y] += amount
                    amount = 0.0
                y += step
        mean[:, x] = col
    return mean


def render_mean(spec):
    """The noise-free mean of every pixel (full scale), the largest code, the truth and the
    pixels' dark offsets (full scale; None without ``pixel_errors``)."""
    pinhole = spec.get("lens", {}).get("model") == "pinhole"
    if pinhole:
        ln = spec["lens"]
        w, h = int(ln["width"]), int(ln["height"])
        dirs, theta = pinhole_directions(w, h, *(float(ln[k]) for k in ("fx", "fy", "cx", "cy")))
        f = cx = cy = None
    else:
        binning = int(spec.get("binning", 4))
        w, h, f, cx, cy = lens(binning)
        dirs, theta = pixel_directions(w, h, f, cx, cy, spec.get("sampling") == "unit")
    heading = float(spec["heading_deg"])
    if "time" in spec:
        sun_az, sun_el = astropy_sun(spec["time"], float(spec["lat"]), float(spec["lon"]))
    else:
        sun_az, sun_el = float(spec["sun_azimuth_deg"]), float(spec["sun_elevation_deg"])
    s = sun_vector(sun_az, sun_el, heading)
    rot = tilt_matrix(float(spec.get("pitch_deg", 0.0)), float(spec.get("roll_deg", 0.0)))
    tilted = not np.allclose(rot, np.eye(3))
    cam_dirs = dirs
    if tilted:
        dirs = dirs @ rot.T
    model = spec.get("model", "improved-berry")
    dop_max = float(spec.get("dop_max", 0.7))
    a, k1, k2 = (float(spec.get(k, v)) for k, v in (("A", 0.2), ("k1", 1.0), ("k2", 1.0)))
    if model == "rayleigh":
        psi, dop = rayleigh(dirs, s, dop_max)
        rad = cie_clear(dirs, s)
    elif model in ("improved-berry", "twisted-berry", "two-scale-berry"):
        a_below = spec.get("A_below") if model == "two-scale-berry" else None
        twist = float(spec.get("twist_deg", 0.0)) if model == "twisted-berry" else 0.0
        psi, dop = berry(dirs, s, a, k1, k2, dop_max, twist, a_below)
        rad = cie_clear(dirs, s)
    elif model in ("pan", "queen"):
        psi, dop, rad = pyskylumos_sky(model, dirs, sun_az, sun_el, heading, dop_max)
    else:
        raise SystemExit(f"unknown model {model}")
    if tilted:
        psi = transport(psi, dirs, rot)
    exposure = float(spec.get("exposure", 0.4))
    intensity = exposure * rad
    sun_cos = math.cos(math.radians(SUN_RADIUS_DEG))
    clouds = spec.get("clouds")
    sun_trans = 1.0
    cloud_fov = 0.0
    if clouds is not None:
        tau_v = cloud_depth(clouds, dirs, heading)
        trans, own = cloud_light(clouds, dirs, s, tau_v)
        tau_sun = cloud_depth(clouds, s.reshape(1, 1, 3), heading)[0, 0]
        sun_trans = math.exp(-tau_sun / max(s[2], 0.05))
        # Stokes of the sky behind, attenuated, plus the cloud's unpolarized light.
        pol = trans * intensity * dop * np.exp(2j * psi)
        intensity = trans * intensity + exposure * own
        dop = np.abs(pol) / np.maximum(intensity, 1e-300)
        psi = 0.5 * np.angle(pol)
        in_fov = theta <= math.radians(float(spec.get("fov_deg", 88.0)) / 2.0)
        cloud_fov = float((tau_v[in_fov] > 0.1).mean())
    disc = spec.get("sun_disc")
    if disc is None:
        if sun_trans > 0.05:
            intensity = np.where((dirs * s).sum(-1) >= sun_cos, 1e3 * sun_trans, intensity)
    else:
        # The disc as a lens shows it, written from its description (README, The sun disc):
        # the 0.53° disc, unpolarized glare falling off as (rho/gamma)^n, the circumsolar sky
        # capped at `aureole_cap`; blooming is applied to the pixel means below.
        rho = math.radians(0.2665)
        gamma = np.arccos(np.clip((dirs * s).sum(-1), -1.0, 1.0))
        sky = np.minimum(intensity, float(disc.get("aureole_cap", 1.0)))
        glare = float(disc.get("glare_peak", 20.0)) * (rho / np.maximum(gamma, rho)) ** float(
            disc.get("glare_exponent", 2.0)
        )
        disc_light = np.where(gamma <= rho, float(disc.get("disc_intensity", 1e3)), 0.0)
        total = sky + sun_trans * (glare + disc_light)
        dop = dop * sky / np.maximum(total, 1e-300)
        intensity = total
    intensity = np.where(theta <= math.radians(LENS_LIMIT_DEG), intensity, 0.0)
    intensity = np.where(dirs[..., 2] > 0.0, intensity, 0.0)  # the ground is dark
    # The mosaic (DESIGN.md §4): row 0 = [90°, 45°], row 1 = [135°, 0°]; the camera reports
    # ψ_pol = −ψ_C (its angles run counter-clockwise as displayed).
    sense = -1.0 if spec.get("polarizer_flipped") else 1.0
    psi_pol = -sense * psi
    v, u = np.mgrid[0:h, 0:w]
    alpha = np.where(v % 2 == 0, np.where(u % 2 == 0, 90.0, 45.0), np.where(u % 2 == 0, 135.0, 0.0))
    gain = np.ones_like(alpha)
    pol = spec.get("polarizer")
    if pol:
        # Each micro-polarizer's own gain and true angle (channel order 0°, 45°, 90°, 135°).
        g = [float(x) for x in pol.get("gain", [1, 1, 1, 1])]
        da = [float(x) for x in pol.get("angle_offset_deg", [0, 0, 0, 0])]
        nominal = alpha.copy()
        # Smooth maps over the sensor (vignetting-like): each channel's gain times
        # (1 + gain_radial·r²) and its angle plus angle_radial_deg·r², r the distance of the
        # pixel's unit centre from the image centre over half the image diagonal.
        gr = [float(x) for x in pol.get("gain_radial", [0, 0, 0, 0])]
        ar = [float(x) for x in pol.get("angle_radial_deg", [0, 0, 0, 0])]
        r2 = radial2(w, h)
        for k, a in enumerate((0.0, 45.0, 90.0, 135.0)):
            gain = np.where(nominal == a, g[k] * (1.0 + gr[k] * r2), gain)
            alpha = np.where(nominal == a, a + da[k] + ar[k] * r2, alpha)
    offset = None
    pix = spec.get("pixel_errors")
    if pix:
        prng = np.random.default_rng(int(pix.get("seed", 1)))
        gain = gain * (1.0 + prng.uniform(-1.0, 1.0, alpha.shape) * float(pix.get("gain", 0.0)))
        alpha = alpha + prng.uniform(-1.0, 1.0, alpha.shape) * float(pix.get("angle_deg", 0.0))
        offset = prng.uniform(-1.0, 1.0, alpha.shape) * float(pix.get("offset", 0.0))
    mean = 0.5 * gain * intensity * (1 + dop * np.cos(2 * psi_pol - 2 * np.radians(alpha)))
    if disc is not None:
        mean = bloom(mean, float(disc.get("bloom_fraction", 0.01)), float(disc.get("bloom_up", 0.67)))
    bits = int(spec.get("bits", 8))
    max_code = (1 << bits) - 1
    fw = float(spec.get("full_well_e", 10500.0))
    read = float(spec.get("read_noise_e", 2.5))
    del cam_dirs
    out = {"heading_deg": heading, "sun_azimuth_deg": sun_az, "sun_elevation_deg": sun_el}
    out["sun_bearing_deg"] = (sun_az - heading) % 360.0
    if clouds is not None:
        out["cloud_fov_fraction"] = cloud_fov
        out["sun_transmittance"] = sun_trans
    out["spec"] = {"A": a, "k1": k1, "k2": k2, "model": model}
    if model == "improved-berry" and not tilted and not pinhole and clouds is None and spec.get("crb", True):
        spec = dict(spec, sun_azimuth_deg=sun_az, sun_elevation_deg=sun_el)
        out["crb_bearing_deg"] = crb(spec, w, h, f, cx, cy, s, (a, k1, k2), exposure, fw, read, max_code)
    return mean, max_code, out, offset


def crb(spec, w, h, f, cx, cy, s, atmos, exposure, fw, read, max_code):
    """Cramér–Rao bound (degrees) of the sun bearing δ from the units in the FOV, the unknowns
    being δ, the sun elevation, A, k1, k2 and every unit's intensity and DOP."""
    fov = float(spec.get("fov_deg", 88.0))
    rows, cols = np.mgrid[0 : h // 2, 0 : w // 2]
    u, v = 2 * cols + 0.5, 2 * rows + 0.5
    r = np.hypot(u - cx, v - cy)
    th = r / f
    keep = th <= math.radians(fov / 2)
    ph = np.arctan2(v - cy, u - cx)[keep]
    th = th[keep]
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    dop_max = float(spec.get("dop_max", 0.7))
    sun_az, sun_el = float(spec["sun_azimuth_deg"]), float(spec["sun_elevation_deg"])
    heading = float(spec["heading_deg"])

    def field(par):
        dh, de, a, k1, k2 = par
        ss = sun_vector(sun_az, sun_el + de, heading - dh)
        return berry(d, ss, a, k1, k2, dop_max)

    p0 = np.array([0.0, 0.0, *atmos])
    psi, dop = field(p0)
    intensity = exposure * cie_clear(d, s)
    ok = ((d * s).sum(-1) < math.cos(math.radians(SUN_RADIUS_DEG + 1))) & (dop > 0.03)
    ok &= 0.5 * intensity * (1 + dop) < 0.98  # not saturated
    steps = np.array([1e-5, 1e-5, 1e-5, 1e-5, 1e-5])
    grads = []
    for i, hstep in enumerate(steps):
        pp, pm = p0.copy(), p0.copy()
        pp[i] += hstep
        pm[i] -= hstep
        dpsi = np.angle(np.exp(2j * (field(pp)[0] - field(pm)[0]))) / 2
        grads.append(dpsi / (2 * hstep))
    g = np.stack(grads, -1)[ok]
    q = 1.0 / max_code
    info = unit_fisher_psi(intensity[ok], dop[ok], psi[ok], 1.0 / fw, (read / fw) ** 2 + q * q / 12, max_code)
    j = np.einsum("n,ni,nj->ij", info, g, g)
    cov = np.linalg.inv(j)
    # δ = α − H: the bearing's variance is the heading's; δ and the elevation are in degrees.
    return math.sqrt(cov[0, 0])  # the parameters are in degrees


def write_pgm(path, codes, max_code):
    h, w = codes.shape
    with open(path, "wb") as fh:
        fh.write(f"P5\n{w} {h}\n{max_code}\n".encode())
        if max_code < 256:
            fh.write(codes.astype(np.uint8).tobytes())
        else:
            fh.write(codes.astype(">u2").tobytes())


def main():
    spec = json.loads(Path(sys.argv[1]).read_text())
    out_dir = Path(sys.argv[2])
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = {}
    for fr in spec["frames"]:
        codes, max_code, t = render(fr)
        name = fr["name"]
        write_pgm(out_dir / f"{name}.pgm", codes, max_code)
        truth[name] = t
    (out_dir / "truth.json").write_text(json.dumps(truth, indent=1))


if __name__ == "__main__":
    main()
