"""`dfdcal fit`: one PSF model per family fitted jointly to every measured edge (docs/fit.md).

Likelihood
    Every used edge e of every capture contributes its LSF samples y_j (positions x_j in
    pixels along the edge normal) with the measured uncertainty sigma_j:
    ln L = -chi2 / (2 s^2) - N ln s - sum ln(sqrt(2 pi) sigma_j), chi2 = sum ((y - m) / sigma)^2,
    where s is a noise-scale nuisance parameter (are the measured sigmas right?) and
    m_j = LSF of the model at (x_j - delta_e). The model LSF of a capture is the inverse FT of
    the family's radial OTF times the pixel aperture along the edge normal (projection-slice,
    eq. 74-77) on a grid of 1/8 px, linearly interpolated, exactly as RadialPSF.lsf does.
    Because the interpolation is linear, chi2 is a quadratic form in the gridded model with a
    tridiagonal matrix accumulated once from the data: one evaluation costs one OTF and one
    inverse FFT per (distance, f-number, pixel-aperture class), whatever the number of edges
    and samples.

    delta_e is the optical centre offset of each edge (the measured edge position vs the
    PSF centre): profiled at the MAP by Gauss-Newton; for the posterior it is integrated out
    in the Laplace approximation evaluated at every theta (Likelihood.marginalize_shifts). With symmetric
    weights it would be orthogonal to every width parameter (odd vs even derivative); a
    noisier bright side correlates them a little (a few % on the blur uncertainty).

Priors (from the nominal camera of the measurements file, i.e. the manifest)
    focal length  N(F_nom, 2 %), box +-8 %; focus distance N(D_nom, 5 %), box +-25 %;
    each f-number N(f_nom, 5 %) (a sixth of a stop), box +-20 %; shape parameters uniform
    over the family's box; noise scale log-uniform on [0.1, 10].
    Blur against distance identifies D_focus and the two slopes P F^2 / (2 f_i (D_f - F)),
    eq. (7); the prior splits F from the f-numbers (see dfdcal.optics.families).

MAP by nlopt in box-normalized identified coordinates (ln F, D_f, ln A_1, ln A_2, shape):
a global search (default GN_CRS2_LM, controlled random search with local mutation: robust on
a smooth, bounded, low-dimensional problem within ~1000 evaluations, and seedable), then a
local polish (default LN_BOBYQA: derivative-free quadratic trust region with bounds, fast on
smooth objectives), repeated after refining the edge offsets, and a last BOBYQA run in
coordinates whitened by the Hessian. The noise scale is profiled (s^2 = chi2 / N).

Posterior by emcee (DEMove 0.8 + DESnookerMove 0.2) in the same identified coordinates plus
ln s, walkers started from the Laplace approximation at the MAP, seeded (emcee's own
RandomState), burn-in the first fifth; the chain counts as converged only if the kept part
is at least MIN_CHAIN_TAU integrated autocorrelation times long.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft

from dfdcal.errors import InputError
from dfdcal.io.measurements import MeasurementSet
from dfdcal.optics.families import FAMILY_NAMES, Family, blur_radius_px, get_family, lsf_to_otf, param_names
from dfdcal.optics.camera import Camera
from dfdcal.io.psffile import MeasuredTable, PSFRecord

OVERSAMPLE = 8            # fine-grid samples per pixel (matches dfdcal.optics.psf.DEFAULT_OVERSAMPLE)
LOG_NOISE_BOUNDS = (math.log(0.1), math.log(10.0))
MIN_CHAIN_TAU = 50        # a chain shorter than this many autocorrelation times is not converged
F_NUMBER_MATCH = 0.01     # relative tolerance between a capture's f-number and the camera's


@dataclass(frozen=True)
class Prior:
    """Truncated-normal priors on the camera, uniform on the shape, from the nominal camera."""

    names: tuple[str, ...]
    center: np.ndarray
    sd: np.ndarray            # inf: uniform inside the box
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def for_family(cls, family: Family, nominal: Camera) -> "Prior":
        F, Df = nominal.focal_length_m, nominal.focus_distance_m
        f1, f2 = nominal.f_numbers
        center = [F, Df, f1, f2]
        rel_sd = [0.02, 0.05, 0.05, 0.05]
        rel_box = [0.08, 0.25, 0.20, 0.20]
        lo = [c * (1 - b) for c, b in zip(center, rel_box)]
        hi = [c * (1 + b) for c, b in zip(center, rel_box)]
        lo[1] = max(lo[1], 1.5 * hi[0])              # keep D_focus well beyond F
        sd = [c * r for c, r in zip(center, rel_sd)]
        for b in family.shape_bounds:
            center.append(0.5 * (b[0] + b[1]))
            sd.append(np.inf)
            lo.append(b[0])
            hi.append(b[1])
        return cls(param_names(family), *(np.array(v, float) for v in (center, sd, lo, hi)))

    def log_prob(self, theta):
        """Log prior (up to a constant) for theta of shape (..., d); -inf outside the box."""
        theta = np.asarray(theta, float)
        inside = np.all((theta >= self.lo) & (theta <= self.hi), axis=-1)
        z = np.where(np.isfinite(self.sd), (theta - self.center) / self.sd, 0.0)
        return np.where(inside, -0.5 * np.sum(z * z, axis=-1), -np.inf)

    def describe(self) -> list[str]:
        out = []
        for n, c, s, lo, hi in zip(self.names, self.center, self.sd, self.lo, self.hi):
            kind = f"normal({c:.6g}, sd {s:.3g})" if np.isfinite(s) else "uniform"
            out.append(f"{n}: {kind} on [{lo:.6g}, {hi:.6g}]")
        return out


# --- data ------------------------------------------------------------------------------------

@dataclass
class EdgeSet:
    """The used edges of a measurement set, flattened for the likelihood."""

    camera: Camera                     # nominal
    capture: list[str]                 # per edge
    edge_index: list[int]
    distance_m: np.ndarray             # per edge
    f_index: np.ndarray                # per edge: 0 -> f_number_1, 1 -> f_number_2
    angle_rad: np.ndarray
    x: list[np.ndarray]
    y: list[np.ndarray]
    sigma: list[np.ndarray]

    @property
    def n_edges(self):
        return len(self.x)


def collect_edges(ms: MeasurementSet, source: str = "measurements") -> EdgeSet:
    """The used edges of ``ms``; InputError if they cannot constrain a fit (what to capture)."""
    nominal = ms.camera.f_numbers
    cols = {k: [] for k in ("capture", "edge_index", "distance_m", "f_index", "angle_rad",
                            "x", "y", "sigma")}
    for cap in ms.captures:
        match = [i for i, f in enumerate(nominal) if abs(cap.f_number / f - 1) < F_NUMBER_MATCH]
        if not match:
            raise InputError(
                f"{source}: capture {cap.name}: f_number {cap.f_number:g} matches neither camera "
                f"f-number (f/{nominal[0]:g}, f/{nominal[1]:g}); fix the manifest's f_number or "
                "its camera and re-run `dfdcal measure`")
        for k, e in enumerate(cap.edges):
            if not e.used:
                continue
            x, y, s = (np.asarray(a, float) for a in (e.x_px, e.lsf, e.lsf_sigma))
            ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(s) & (s > 0)
            if ok.sum() < 8:
                raise InputError(f"{source}: capture {cap.name} edge {k}: fewer than 8 LSF samples "
                                 "with finite values and lsf_sigma > 0; re-run `dfdcal measure`")
            for key, v in (("capture", cap.name), ("edge_index", k), ("distance_m", cap.distance_m),
                           ("f_index", match[0]), ("angle_rad", math.radians(e.angle_deg)),
                           ("x", x[ok]), ("y", y[ok]), ("sigma", s[ok])):
                cols[key].append(v)
    es = EdgeSet(ms.camera, cols["capture"], cols["edge_index"], np.array(cols["distance_m"], float),
                 np.array(cols["f_index"], int), np.array(cols["angle_rad"], float),
                 cols["x"], cols["y"], cols["sigma"])
    _check_coverage(es, source, n_params=0)     # the edge count is checked per family
    return es


def _check_coverage(es: EdgeSet, source: str, n_params: int) -> None:
    if es.n_edges == 0:
        raise InputError(f"{source}: no used edges (all rejected or none measured); see the "
                         "reject reasons of `dfdcal measure` and capture the chart again")
    dists = np.unique(np.round(es.distance_m, 6))
    if dists.size == 1:
        raise InputError(f"{source}: all used edges are at one distance ({dists[0]:g} m); blur vs "
                         "distance needs captures at 3 or more distances across the working range "
                         "(`dfdcal plan` recommends 11)")
    for i, f in enumerate(es.camera.f_numbers):
        d = np.unique(np.round(es.distance_m[es.f_index == i], 6))
        if d.size < 2:
            raise InputError(f"{source}: f/{f:g} has used edges at {d.size} distance(s); capture "
                             f"f/{f:g} at 2 or more distances (better: every calibration distance)")
    if dists.size < 3:
        raise InputError(f"{source}: used edges at only {dists.size} distances cannot test the "
                         "thin-lens blur law; capture at 3 or more distances across the working "
                         "range (`dfdcal plan` recommends 11)")
    if es.n_edges < 2 * n_params:
        raise InputError(f"{source}: {es.n_edges} used edges cannot constrain the "
                         f"{n_params}-parameter model; capture at least {2 * n_params} usable "
                         "edges in total (more distances or more edges per capture)")


# --- fast likelihood ---------------------------------------------------------------------------

def _aperture_class(angle_rad):
    """Pixel-aperture class of an edge normal: sinc(fx) sinc(fy) along the normal depends only on
    the angle folded into [0, 45] deg; within a 5-degree class it changes by < 3e-3 up to
    0.5 cy/px (first order in the angle: (pi^2/3) rho^2 sin a cos a da)."""
    a = np.degrees(np.asarray(angle_rad)) % 90.0
    return 5 * np.round(np.minimum(a, 90.0 - a) / 5.0).astype(int)


# a coarse ladder of fast FFT sizes: few distinct sizes = few batched FFTs per evaluation
_FFT_SIZES = np.array(sorted({2**i * m for i in range(5, 14) for m in (2, 3)}))


#: Largest sample stride of the per-edge offset marginalization (samples are 1/4 px apart).
SHIFT_STRIDE = 4


def _edge_stride(x_px, lsf) -> int:
    """Stride for an edge's samples: at most half its rms width apart, at most SHIFT_STRIDE."""
    x_px, lsf = np.asarray(x_px, float), np.clip(np.asarray(lsf, float), 0, None)
    wsum = max(float(lsf.sum()), 1e-300)
    mean = float((lsf * x_px).sum()) / wsum
    width = np.sqrt(max(float((lsf * (x_px - mean) ** 2).sum()) / wsum, 0.0))
    spacing = float(np.median(np.diff(x_px))) if x_px.size > 1 else 1.0
    return int(np.clip(np.floor(0.5 * width / spacing), 1, SHIFT_STRIDE))


def _marginalization_subsample(edges):
    """Samples for the offset marginalization: every s_e-th sample of each edge (s_e from
    ``_edge_stride``: sharp LSFs keep every sample, their slope is not smooth on a 1-px
    scale). Returns (indices into the concatenated samples, per-edge starts, strides)."""
    sizes = [x.size for x in edges.x]
    offsets = np.cumsum([0] + sizes[:-1])
    strides = np.array([_edge_stride(x, y) for x, y in zip(edges.x, edges.y)])
    picks = [o + np.arange(0, n, st) for o, n, st in zip(offsets, sizes, strides)]
    starts = np.concatenate([[0], np.cumsum([len(p) for p in picks])[:-1]])
    return np.concatenate(picks), starts, strides.astype(float)


class Likelihood:
    """Vectorized ln L(theta, s) of one family over an EdgeSet (see the module docstring)."""

    def __init__(self, edges: EdgeSet, family: Family, prior: Prior, oversample: int = OVERSAMPLE,
                 near_theta=None):
        """``near_theta``: size the FFT grids for parameters near this point (the MAP, for the
        sampler) instead of for the whole prior box (the global search)."""
        self.edges, self.family, self.prior = edges, family, prior
        self.pitch = edges.camera.pixel_pitch_m
        self.h = 1.0 / oversample
        # settings = (distance, f-number): one OTF each; groups add the pixel-aperture class
        settings = list(zip(np.round(edges.distance_m, 9), edges.f_index))
        s_uniq = sorted(set(settings))
        self.s_distance = np.array([k[0] for k in s_uniq], float)
        self.s_f_index = np.array([k[1] for k in s_uniq], int)
        self.setting_of_edge = np.array([s_uniq.index(k) for k in settings])
        # each setting's grid period holds its data span plus the widest PSF allowed there
        # (prior box, or 1.3x the MAP), so nothing wraps around into the data
        support = self._support(near_theta)
        x_max = np.zeros(len(s_uniq))
        for e, x in enumerate(edges.x):
            x_max[self.setting_of_edge[e]] = max(x_max[self.setting_of_edge[e]], np.max(np.abs(x)))
        need = np.maximum(2 * x_max + 8, x_max + support + 8) * oversample
        self.s_n = _FFT_SIZES[np.searchsorted(_FFT_SIZES, need)]
        keys = [(self.setting_of_edge[e], c) for e, c in enumerate(_aperture_class(edges.angle_rad))]
        uniq = sorted(set(keys), key=lambda k: (self.s_n[k[0]], k))    # groups sorted by grid size
        self.group_of_edge = np.array([uniq.index(k) for k in keys])
        self.g_setting = np.array([k[0] for k in uniq], int)
        g_n = self.s_n[self.g_setting]
        self.g_offset = np.concatenate([[0], np.cumsum(g_n)[:-1]])
        self.size = int(np.sum(g_n))
        # one bucket per grid size: settings and groups that share one batched irfft
        self.buckets = []
        for n in np.unique(g_n):
            groups = np.flatnonzero(g_n == n)
            s_in = np.unique(self.g_setting[groups])
            rho = np.fft.rfftfreq(int(n), d=self.h)
            ang = np.radians([uniq[g][1] for g in groups])
            aperture = np.sinc(rho * np.cos(ang)[:, None]) * np.sinc(rho * np.sin(ang)[:, None])
            self.buckets.append((int(n), rho, s_in, np.searchsorted(s_in, self.g_setting[groups]),
                                 aperture))
        self.n_points = int(sum(x.size for x in edges.x))
        self.log_norm = -float(sum(np.sum(np.log(np.sqrt(2 * np.pi) * s)) for s in edges.sigma))
        self._marginal_shifts = False
        self._subsample = _marginalization_subsample(edges)
        self.set_shifts(np.zeros(edges.n_edges))

    def _support(self, near_theta):
        """Per-setting PSF support (px) for the prior box or near a parameter point."""
        fam, p = self.family, self.prior
        if near_theta is None:
            corners = np.array(np.meshgrid(*[(p.lo[i], p.hi[i]) for i in range(4)])).reshape(4, -1).T
            r = np.max(np.abs(self.radii(corners)), axis=0)
            shape, f = tuple(b[1] for b in fam.shape_bounds), p.lo[2:4]
        else:
            near_theta = np.asarray(near_theta, float)
            r = 1.3 * np.abs(self.radii(near_theta[None])[0])
            shape, f = tuple(1.3 * near_theta[4:]), near_theta[2:4]
        f_min = np.where(self.s_f_index == 0, f[0], f[1])
        return np.array([fam.support_px(ri, fi, shape, self.pitch) for ri, fi in zip(r, f_min)])

    def set_shifts(self, shifts):
        """Accumulate the tridiagonal sufficient statistics for per-edge centre offsets."""
        self.shifts = np.asarray(shifts, float)
        gi, ti, wy, ww, yy = [], [], [], [], 0.0
        self._points = []
        for e in range(self.edges.n_edges):
            g = self.group_of_edge[e]
            n = self.s_n[self.g_setting[g]]
            pos = (self.edges.x[e] - self.shifts[e]) / self.h + n // 2
            i0 = np.floor(pos).astype(int)
            if i0.min() < 0 or i0.max() >= n - 1:
                raise AssertionError("fit grid too small for the data")  # sized in __init__
            t = pos - i0
            w = 1.0 / self.edges.sigma[e] ** 2
            idx = self.g_offset[g] + i0
            self._points.append((idx, t))
            gi.append(idx), ti.append(t), wy.append(w * self.edges.y[e]), ww.append(w)
            yy += float(np.sum(w * self.edges.y[e] ** 2))
        idx, t, wy, w = (np.concatenate(v) for v in (gi, ti, wy, ww))
        sub, starts, strides = self._subsample
        self._sub = (idx[sub], t[sub], np.concatenate(self.edges.y)[sub], w[sub], starts, strides)
        size = self.size
        self._b = (np.bincount(idx, wy * (1 - t), size) + np.bincount(idx + 1, wy * t, size))
        self._d = (np.bincount(idx, w * (1 - t) ** 2, size) + np.bincount(idx + 1, w * t * t, size))
        self._o = np.bincount(idx, w * t * (1 - t), size)[:-1]
        self._c = yy

    def f_numbers(self, theta):
        """Effective f-number of each setting, (W, S)."""
        return np.where(self.s_f_index == 0, theta[:, 2:3], theta[:, 3:4])

    def radii(self, theta):
        """Blur radius (px) of each setting for theta (W, d) -> (W, S), eq. (7), (15)."""
        theta = np.atleast_2d(theta)
        return blur_radius_px(theta[:, 0:1], theta[:, 1:2], self.f_numbers(theta), self.s_distance,
                              self.pitch)

    def model_grid(self, theta):
        """Model LSF of every group on its fine grid, concatenated: (W, size); group g occupies
        [g_offset[g], g_offset[g] + n) with x = 0 at offset + n // 2."""
        theta = np.atleast_2d(np.asarray(theta, float))
        R, f = self.radii(theta), self.f_numbers(theta)
        shape = tuple(theta[:, 4 + i][:, None, None] for i in range(len(self.family.shape_params)))
        parts = []
        for n, rho, s_in, g_s, aperture in self.buckets:
            H = self.family.otf(rho[None, None, :], R[:, s_in, None], f[:, s_in, None], shape,
                                self.pitch)
            line = sfft.irfft(H[:, g_s] * aperture[None], n=n, axis=-1) / self.h
            parts.append(np.fft.fftshift(line, axes=-1).reshape(len(theta), -1))
        return np.concatenate(parts, axis=1)

    def chi2(self, theta, L=None):
        """chi2 for each row of theta (W, d) in O(G n) through the tridiagonal statistics
        (``L``: the model grids, if already computed)."""
        L = self.model_grid(theta) if L is None else L
        # einsum, not BLAS: a threaded GEMV is far slower than this on a busy 2-core machine
        return (self._c + np.einsum("wi,wi->w", L, L * self._d - 2.0 * self._b)
                + 2.0 * np.einsum("wi,wi->w", L[:, :-1], L[:, 1:] * self._o))

    def log_like(self, theta, log_s, chi2=None):
        s2 = np.exp(2.0 * np.asarray(log_s, float))
        if not self._marginal_shifts:
            chi2 = self.chi2(theta) if chi2 is None else chi2
            return -0.5 * chi2 / s2 - self.n_points * 0.5 * np.log(s2) + self.log_norm
        L = self.model_grid(theta)
        gain, log_h = self._shift_gain(L)
        n_free = self.n_points - self.edges.n_edges
        return (-0.5 * (self.chi2(theta, L) - gain) / s2 - 0.5 * n_free * np.log(s2)
                - 0.5 * log_h + self.log_norm)

    def marginalize_shifts(self, on: bool = True):
        """Integrate the per-edge offsets out instead of fixing them (for the sampler).

        Per edge, chi2(D) ~ chi2 - 2 D g_e + D^2 H_e about the current offset, with
        g_e = sum w (y - m) m' and H_e = sum w m'^2 evaluated *at each theta*; a flat prior on
        D gives ln L + g_e^2 / (2 s^2 H_e) - ln(H_e) / 2 + ln s. By Cauchy-Schwarz
        g_e^2 / H_e <= chi2_e, so the correction never exceeds the edge's own misfit and
        the posterior stays proper (a correction linearized once at the MAP does not: it
        grows without bound away from it). This matters when lsf_sigma is asymmetric
        (bright side noisier), which correlates offset and width.
        """
        self._marginal_shifts = bool(on)

    def _shift_gain(self, L):
        """(sum_e g_e^2 / H_e, sum_e ln H_e) for each row of the model grids L (W, size).

        g_e and H_e are sums over an edge's samples of functions that are smooth on the
        scale of the LSF width; every s_e-th sample, weighted by s_e (see ``_edge_stride``),
        estimates them at a fraction of the cost of a full pass.
        """
        idx, t, y, w, starts, stride = self._sub
        La = np.take(L, idx, axis=1)
        d = np.take(L, idx + 1, axis=1)
        d -= La                                   # h * slope
        r = y - La
        r -= t * d                                # residual y - m
        wd = w * d
        g = stride * np.add.reduceat(wd * r, starts, axis=1)
        H = np.maximum(stride * np.add.reduceat(wd * d, starts, axis=1), 1e-300)
        # g and H carry h and h^2, which cancel in g^2 / H; ln H gets -2 ln h per edge
        log_h = np.sum(np.log(H), axis=1) - 2 * len(starts) * np.log(self.h)
        return np.sum(g * g / H, axis=1), log_h

    def profiled(self, theta):
        """ln L maximized over the noise scale (s^2 = chi2 / N, kept in its prior box)."""
        c2 = self.chi2(theta)
        log_s = np.clip(0.5 * np.log(np.maximum(c2, 1e-300) / self.n_points), *LOG_NOISE_BOUNDS)
        return self.log_like(theta, log_s, c2), log_s

    def log_posterior(self, full, chunk=8):
        """emcee target: full = (W, d + 1) with ln s last; vectorized in chunks of a few walkers
        (larger batches fall out of cache and are slower per walker)."""
        full = np.atleast_2d(full)
        if len(full) > chunk:
            return np.concatenate([self.log_posterior(full[i:i + chunk], chunk)
                                   for i in range(0, len(full), chunk)])
        theta, log_s = full[:, :-1], full[:, -1]
        lp = self.prior.log_prob(theta)
        lp = np.where((log_s >= LOG_NOISE_BOUNDS[0]) & (log_s <= LOG_NOISE_BOUNDS[1]), lp, -np.inf)
        out = np.full(len(full), -np.inf)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = lp[ok] + self.log_like(theta[ok], log_s[ok])
        return out

    def per_edge(self, theta):
        """Model and its x-derivative at every edge's samples for one theta."""
        L = self.model_grid(theta)[0]
        out = []
        for idx, t in self._points:
            out.append(((1 - t) * L[idx] + t * L[idx + 1], (L[idx + 1] - L[idx]) / self.h))
        return out

    def pointwise_log_like(self, theta, log_s):
        """ln p(y_j | theta, s) for every sample j (for WAIC); theta (S, d) -> (S, N)."""
        rows = []
        ys = np.concatenate(self.edges.y)
        sig = np.concatenate(self.edges.sigma)
        idx = np.concatenate([p[0] for p in self._points])
        t = np.concatenate([p[1] for p in self._points])
        for th, ls in zip(np.atleast_2d(theta), np.atleast_1d(log_s)):
            L = self.model_grid(th)[0]
            m = (1 - t) * L[idx] + t * L[idx + 1]
            s = np.exp(ls) * sig
            rows.append(-0.5 * ((ys - m) / s) ** 2 - np.log(np.sqrt(2 * np.pi) * s))
        return np.array(rows)



# --- MAP ---------------------------------------------------------------------------------------

GLOBAL_ALGORITHMS = ("GN_CRS2_LM", "GN_DIRECT_L", "GN_ISRES", "GN_ESCH", "none")
LOCAL_ALGORITHMS = ("LN_BOBYQA", "LN_SBPLX", "LN_NELDERMEAD", "LN_COBYLA")


@dataclass
class MapResult:
    theta: np.ndarray
    log_s: float
    log_like: float
    log_post: float
    evaluations: int
    at_bound: list[str]


def _nlopt_run(algorithm: str, fun, x0, dim, max_eval, seed, tol=1e-7, bounds=(0.0, 1.0),
               initial_step=0.02):
    import nlopt

    opt = nlopt.opt(getattr(nlopt, algorithm), dim)
    opt.set_lower_bounds(np.full(dim, bounds[0]))
    opt.set_upper_bounds(np.full(dim, bounds[1]))
    opt.set_min_objective(lambda u, grad: float(fun(u)))
    opt.set_maxeval(int(max_eval))
    opt.set_xtol_rel(tol)
    opt.set_ftol_abs(1e-4)          # in ln posterior: far below anything the data resolve
    if algorithm.startswith("LN_"):
        opt.set_initial_step(initial_step)
    nlopt.srand(int(seed))
    x0 = np.clip(x0, *bounds)
    try:
        u = opt.optimize(x0)
    except nlopt.RoundoffLimited:
        u = x0
    return np.asarray(u), opt.get_numevals()


def to_identified(theta):
    """theta (..., d) -> q = (ln F, D_focus, ln A_1, ln A_2, shape...), A_i = F^2 / (f_i (D_f - F))
    the two slopes of blur vs 1/D_o (eq. 7) that the data identify; the ridge F^2 / f_i = const
    becomes the ln F axis, which only the prior constrains."""
    theta = np.asarray(theta, float)
    F, Df = theta[..., 0], theta[..., 1]
    q = theta.copy()
    q[..., 0] = np.log(F)
    q[..., 2] = np.log(F * F / (theta[..., 2] * (Df - F)))
    q[..., 3] = np.log(F * F / (theta[..., 3] * (Df - F)))
    return q


def from_identified(q):
    """Inverse of :func:`to_identified`."""
    q = np.asarray(q, float)
    theta = q.copy()
    F, Df = np.exp(q[..., 0]), q[..., 1]
    theta[..., 0] = F
    theta[..., 2] = F * F / (np.exp(q[..., 2]) * (Df - F))
    theta[..., 3] = F * F / (np.exp(q[..., 3]) * (Df - F))
    return theta


def log_jacobian(theta):
    """ln |d theta / d q| = ln (F f_1 f_2) (triangular Jacobian of :func:`from_identified`)."""
    theta = np.asarray(theta, float)
    return np.log(theta[..., 0] * theta[..., 2] * theta[..., 3])


def _identified_box(prior: Prior):
    corners = np.array(np.meshgrid(*[(prior.lo[i], prior.hi[i]) for i in range(4)])).reshape(4, -1).T
    full = np.tile(prior.center, (len(corners), 1))
    full[:, :4] = corners
    q = to_identified(full)
    return np.minimum(q.min(axis=0), to_identified(prior.lo)), np.maximum(q.max(axis=0), to_identified(prior.hi))


def _hessian(fun, centre, step):
    """Central-difference Hessian of a vectorized ``fun`` (rows -> values) in one call."""
    d = len(centre)
    E = np.eye(d) * step
    pts = [centre + si * E[i] + sj * E[j] for i in range(d) for j in range(d)
           for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    v = fun(np.array(pts)).reshape(d, d, 4)
    with np.errstate(invalid="ignore"):          # inf - inf next to a prior bound -> nan
        H = (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / (4 * np.outer(step, step))
    return 0.5 * (H + H.T)


def find_map(lik: Likelihood, global_algorithm="GN_CRS2_LM", local_algorithm="LN_BOBYQA",
             seed=0, global_evals=None, shift_rounds=2) -> MapResult:
    """MAP of the physical parameters (noise scale profiled), then per-edge shifts, repeated.

    The optimizers work in box-normalized identified coordinates (:func:`to_identified`), and
    the final polish in coordinates whitened by the Hessian: the identified combinations are
    ~1e4 times sharper than the prior-only ln F direction, a conditioning on which
    derivative-free local methods otherwise stop early.
    """
    p = lik.prior
    dim = len(p.center)
    q_lo, q_hi = _identified_box(p)
    span = q_hi - q_lo
    to_theta = lambda u: from_identified(q_lo + np.asarray(u) * span)      # noqa: E731

    def objective(U):
        """-ln posterior (noise profiled) for rows of U; 1e30 outside the prior box, a large
        finite value that keeps the bounded local methods stable."""
        th = to_theta(np.atleast_2d(U))
        lp = p.log_prob(th)
        out = np.full(len(th), 1e30)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = -(lp[ok] + lik.profiled(th[ok])[0])
        return out

    single = lambda u: objective(u[None])[0]                               # noqa: E731
    u = (to_identified(p.center) - q_lo) / span
    evals = 0
    if global_algorithm != "none":
        u, n = _nlopt_run(global_algorithm, single, u, dim, global_evals or 150 * (dim + 1), seed, 1e-4)
        evals += n
    def along_ridge(u):
        """Exact 1-D minimization over ln F at fixed identified q: the blur radii do not move,
        only the prior does, a direction too flat for the local methods to follow."""
        from scipy.optimize import minimize_scalar

        def f(t):
            v = u.copy()
            v[0] = t
            return single(v)
        r = minimize_scalar(f, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-7})
        v = u.copy()
        v[0] = r.x
        return (v if r.fun < single(u) else u), r.nfev

    for _ in range(shift_rounds + 1):
        u, n = _nlopt_run(local_algorithm, single, u, dim, 200 * (dim + 1), seed)
        u, m = along_ridge(u)
        evals += n + m
        if _refine_shifts(lik, to_theta(u)) < 1e-3:
            break
    # whitened polish: u = u0 + W z with W W^T = H^-1
    H = _hessian(objective, u, np.full(dim, 1e-5))
    evals += 4 * dim * dim
    if np.all(np.isfinite(H)):                    # not on a prior bound
        lam, V = np.linalg.eigh(H)
        W = V / np.sqrt(np.clip(lam, 1e-9 * max(lam.max(), 1e-300), None))
        u0 = u.copy()
        z, n = _nlopt_run(local_algorithm, lambda z: single(u0 + W @ z), np.zeros(dim), dim,
                          200 * (dim + 1), seed, bounds=(-50.0, 50.0), initial_step=1.0)
        evals += n
        if single(u0 + W @ z) < single(u0):
            u = u0 + W @ z
    theta = to_theta(u)
    ll, log_s = lik.profiled(theta[None])
    rel = (theta - p.lo) / (p.hi - p.lo)
    at_bound = [name for name, r in zip(p.names, rel) if r < 1e-3 or r > 1 - 1e-3]
    if not LOG_NOISE_BOUNDS[0] + 1e-6 < log_s[0] < LOG_NOISE_BOUNDS[1] - 1e-6:
        at_bound.append("noise_scale")
    return MapResult(theta, float(log_s[0]), float(ll[0]), float(ll[0] + p.log_prob(theta[None])[0]),
                     evals, at_bound)


def _refine_shifts(lik: Likelihood, theta, iterations=3) -> float:
    """Gauss-Newton for the per-edge centre offsets at fixed theta; returns the largest step."""
    shifts = lik.shifts.copy()
    step = 0.0
    for _ in range(iterations):
        lik.set_shifts(shifts)
        for e, (m, dm) in enumerate(lik.per_edge(theta)):
            w = 1.0 / lik.edges.sigma[e] ** 2
            # model(x - delta - d) ~ m - d m'; least squares for d
            num, den = np.sum(w * (lik.edges.y[e] - m) * -dm), np.sum(w * dm * dm)
            d = float(np.clip(num / den, -0.25, 0.25)) if den > 0 else 0.0
            shifts[e] = float(np.clip(shifts[e] + d, -1.0, 1.0))
            step = max(step, abs(d))
    lik.set_shifts(shifts)
    return step


# --- posterior -------------------------------------------------------------------------------

@dataclass
class Posterior:
    samples: np.ndarray          # thinned, (n, d + 1), ln s last
    log_prob: np.ndarray
    acceptance_fraction: float
    tau: np.ndarray              # integrated autocorrelation time per parameter, in steps
    ess: np.ndarray
    n_walkers: int
    n_steps: int
    burn_in: int
    thin: int
    converged: bool
    message: str
    seconds: float


def _q_log_posterior(lik: Likelihood):
    """ln posterior density in the sampled coordinates (q of :func:`to_identified`, ln s):
    the theta-space posterior plus ln |d theta / d q|."""
    def target(fq):
        fq = np.atleast_2d(fq)
        theta = from_identified(fq[:, :-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            jac = log_jacobian(theta)
        out = lik.log_posterior(np.column_stack([np.nan_to_num(theta, nan=-1.0), fq[:, -1]]))
        return np.where(np.isfinite(jac), out + jac, -np.inf)
    return target


def _laplace_start(target, centre, step, n_walkers, rng):
    """Walkers from N(centre, inverse Hessian of -target), all with a finite target."""
    try:
        cov = np.linalg.inv(_hessian(lambda x: -target(x), centre, step))
        np.linalg.cholesky(cov)
        if not np.all(np.isfinite(cov)):
            raise np.linalg.LinAlgError("non-finite Hessian")
    except np.linalg.LinAlgError:
        cov = np.diag(step**2)   # a tight ball; the ensemble expands during burn-in
    start = np.empty((0, len(centre)))
    while len(start) < n_walkers:
        x = rng.multivariate_normal(centre, 0.25 * cov, size=n_walkers)
        start = np.vstack([start, x[np.isfinite(target(x))]])
    return start[:n_walkers]


def sample_posterior(lik: Likelihood, mp: MapResult, n_walkers=16, n_steps=2500, seed=0,
                     progress=True) -> Posterior:
    """emcee ensemble from around the MAP; diagnostics and the 50-tau convergence rule.

    Samples (ln F, D_focus, ln A_1, ln A_2, shape, ln s) (:func:`to_identified`): the posterior
    is close to Gaussian there, which shortens the autocorrelation time of the F / f ridge.
    """
    import emcee

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    target = _q_log_posterior(lik)
    q_lo, q_hi = _identified_box(lik.prior)
    lo, hi = np.append(q_lo, LOG_NOISE_BOUNDS[0]), np.append(q_hi, LOG_NOISE_BOUNDS[1])
    step = 1e-5 * (hi - lo)
    # a MAP on a bound (e.g. no residual blur, sigma0 = 0): start a few Hessian steps inside
    centre = np.clip(np.append(to_identified(mp.theta), mp.log_s), lo + 3 * step, hi - 3 * step)
    d = len(centre)
    n_walkers = max(int(n_walkers), 2 * d + 2)
    p0 = _laplace_start(target, centre, step, n_walkers, rng)
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
    sampler = emcee.EnsembleSampler(n_walkers, d, target, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(seed).get_state()
    sampler.run_mcmc(p0, n_steps, progress=progress,
                     progress_kwargs={"desc": f"emcee {lik.family.name}", "leave": False})
    burn = n_steps // 5
    chain = sampler.get_chain()[burn:]
    # quiet: emcee would log its own "chain too short" warning; ours below says what to do
    log = logging.getLogger("emcee.autocorr")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        tau = np.asarray(emcee.autocorr.integrated_time(chain, quiet=True), float)
    finally:
        log.setLevel(level)
    kept = n_steps - burn
    tau_max = float(np.max(tau))
    ess = n_walkers * kept / tau
    converged = bool(kept >= MIN_CHAIN_TAU * tau_max)
    if converged:
        message = (f"converged: {kept} steps after burn-in = {kept / tau_max:.0f} x the largest "
                   f"autocorrelation time ({tau_max:.1f} steps)")
    else:
        # total steps whose kept 4/5 are 50 tau, +10 % because tau estimates grow with length
        need = int(math.ceil(MIN_CHAIN_TAU * tau_max * 1.1 / 0.8 / 100.0) * 100)
        message = (f"NOT converged: {kept} steps after burn-in is only {kept / tau_max:.1f} "
                   f"autocorrelation times (tau = {tau_max:.1f} steps, need {MIN_CHAIN_TAU}); "
                   f"re-run with --steps {need} or more")
    thin = max(1, int(tau_max / 2))
    flat = sampler.get_chain(discard=burn, thin=thin, flat=True)
    flat[:, :-1] = from_identified(flat[:, :-1])
    lp = sampler.get_log_prob(discard=burn, thin=thin, flat=True) - log_jacobian(flat[:, :-1])
    return Posterior(flat, lp, float(np.mean(sampler.acceptance_fraction)), tau, ess, n_walkers,
                     n_steps, burn, thin, converged, message, time.perf_counter() - t0)


def waic(lik: Likelihood, samples, max_samples=200, seed=0) -> float:
    """WAIC = -2 (lppd - p_waic) from posterior samples (Watanabe; Gelman et al. 2014)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(samples), size=min(max_samples, len(samples)), replace=False)
    ll = lik.pointwise_log_like(samples[idx, :-1], samples[idx, -1])
    top = ll.max(axis=0)
    lppd = np.sum(top + np.log(np.mean(np.exp(ll - top), axis=0)))
    return float(-2.0 * (lppd - np.sum(np.var(ll, axis=0, ddof=1))))


# --- the whole fit ------------------------------------------------------------------------

MEASURED_RHO = np.linspace(0.0, 2.0, 513)   # the 1/4-px measured LSF resolves up to 2 cy/px


@dataclass
class FitOutput:
    """What :func:`fit_measurements` returns: the psf.h5 record plus objects for the plots."""

    record: PSFRecord
    likelihood: Likelihood            # of the fitted (or, for `measured`, the camera) family
    map: MapResult
    posterior: Posterior | None = None
    report: list[str] = field(default_factory=list)


def _bic(k: int, n: int, log_like: float) -> float:
    """Bayesian information criterion k ln N - 2 ln L_max (Schwarz 1978)."""
    return k * math.log(n) - 2.0 * log_like


def fit_measurements(ms: MeasurementSet, model: str = "auto", n_walkers: int = 16,
                     n_steps: int = 2500, seed: int = 0, global_algorithm: str = "GN_CRS2_LM",
                     local_algorithm: str = "LN_BOBYQA", wavelength_m: float | None = None,
                     progress: bool = True, source: str = "measurements") -> FitOutput:
    """Fit ``model`` ('auto' = every parametric family, keep the lowest BIC) to all used edges.

    MAP (global then local nlopt) for each candidate family, BIC comparison, then the emcee
    posterior of the chosen family (skipped when n_steps == 0). For ``model='measured'`` the
    best parametric family supplies the camera for blur-radius interpolation and the measured
    LSFs become the model (posterior: bootstrap over edges).
    """
    if model not in ("auto",) + FAMILY_NAMES + ("measured",):
        raise InputError(f"--model {model!r}: choose auto, {', '.join(FAMILY_NAMES)} or measured")
    for name, value, allowed in (("global algorithm", global_algorithm, GLOBAL_ALGORITHMS),
                                 ("local algorithm", local_algorithm, LOCAL_ALGORITHMS)):
        if value not in allowed:
            raise InputError(f"{name} {value!r}: choose one of {', '.join(allowed)}")
    if n_steps != 0 and n_steps < 100:
        raise InputError(f"--steps {n_steps}: use 0 (MAP only) or at least 100 (more than "
                         f"{MIN_CHAIN_TAU} autocorrelation times are needed for a converged chain)")
    t0 = time.perf_counter()
    edges = collect_edges(ms, source)
    kw = {} if wavelength_m is None else {"wavelength_m": wavelength_m}
    names = FAMILY_NAMES if model in ("auto", "measured") else (model,)
    fits = {}
    for name in names:
        fam = get_family(name, **kw)
        prior = Prior.for_family(fam, ms.camera)
        _check_coverage(edges, source, len(prior.names) + 1)
        lik = Likelihood(edges, fam, prior)
        fits[name] = (lik, find_map(lik, global_algorithm, local_algorithm, seed))
    n = next(iter(fits.values()))[0].n_points
    comparison = []
    for name, (lik, mp) in fits.items():
        k = len(mp.theta) + 1
        comparison.append({"family": name, "n_params": k, "log_likelihood": mp.log_like,
                           "bic": _bic(k, n, mp.log_like), "waic": np.nan})
    best_bic = min(r["bic"] for r in comparison)
    for r in comparison:
        r["delta_bic"] = r["bic"] - best_bic
    best = min(comparison, key=lambda r: r["bic"])["family"]
    chosen = best if model in ("auto", "measured") else model
    lik, mp = fits[chosen]
    report = [f"{r['family']:>14}: ln L = {r['log_likelihood']:.1f}, k = {r['n_params']}, "
              f"BIC = {r['bic']:.1f} (dBIC {r['delta_bic']:+.1f})" for r in comparison]
    warns = [f"MAP of {chosen} is at the prior bound of {p}: the data push it outside its prior "
             "box (check the manifest's nominal camera, or the model family)"
             for p in mp.at_bound]
    noise = math.exp(mp.log_s)
    if not 0.5 < noise < 2.0:
        warns.append(f"noise scale {noise:.2f}: the measured lsf_sigma "
                     f"{'under' if noise > 1 else 'over'}estimates the scatter about the model by "
                     f"{noise:.2f}x (model misfit or a wrong noise estimate in `dfdcal measure`)")
    rec = PSFRecord(family="measured" if model == "measured" else chosen,
                    param_names=param_names(lik.family), map_theta=mp.theta, noise_scale=noise,
                    nominal_camera=ms.camera, family_config=lik.family.config(),
                    chosen_by="auto: lowest BIC" if model == "auto" else "user",
                    log_likelihood=mp.log_like, log_posterior=mp.log_post, comparison=comparison,
                    residuals=_residuals(lik, mp), warnings=warns)
    diag = {"global_algorithm": global_algorithm, "local_algorithm": local_algorithm,
            "map_evaluations": int(sum(m.evaluations for _, m in fits.values())), "seed": int(seed),
            "priors": "; ".join(lik.prior.describe() + ["noise_scale: log-uniform on [0.1, 10]"])}
    post = None
    if model == "measured":
        rec.param_names, rec.map_theta = param_names(lik.family)[:4], mp.theta[:4]
        rec.family_config = {"camera_family": chosen}
        rec.measured = measured_table(lik, mp.theta)
        diag.update(sampler="bootstrap over the edges of each setting", converged=True,
                    message="non-parametric: posterior draws resample edges")
        report.append(f"measured model: {len(rec.measured.distances_m)} settings, blur-radius "
                      f"interpolation with the {chosen} camera")
    elif n_steps > 0:
        lik_post = Likelihood(edges, lik.family, lik.prior, near_theta=mp.theta)
        lik_post.set_shifts(lik.shifts)
        lik_post.marginalize_shifts()
        post = sample_posterior(lik_post, mp, n_walkers, n_steps, seed, progress)
        rec.samples, rec.sample_noise_scale = post.samples[:, :-1], np.exp(post.samples[:, -1])
        rec.sample_log_prob = post.log_prob
        w = waic(lik_post, post.samples, seed=seed)
        next(r for r in comparison if r["family"] == chosen)["waic"] = w
        diag.update(sampler="emcee DEMove 0.8 + DESnookerMove 0.2", n_walkers=post.n_walkers,
                    n_steps=post.n_steps, burn_in=post.burn_in, thin=post.thin,
                    acceptance_fraction=post.acceptance_fraction, converged=post.converged,
                    message=post.message, tau=post.tau, ess=post.ess, waic=w)
        report.append(f"emcee: {post.n_walkers} walkers x {post.n_steps} steps, acceptance "
                      f"{post.acceptance_fraction:.2f}, tau max {np.max(post.tau):.1f}, "
                      f"min ESS {np.min(post.ess):.0f}, WAIC {w:.1f}")
        report.append(post.message)
        if not post.converged:
            warns.append(post.message)
    else:
        diag.update(sampler="none (--steps 0)", converged=False, message="no posterior sampled")
    diag["seconds"] = time.perf_counter() - t0
    rec.diagnostics = diag
    report.insert(0, f"chosen family: {rec.family}" + (" (lowest BIC)" if model == "auto" else ""))
    return FitOutput(rec, lik, mp, post, report)


def _residuals(lik: Likelihood, mp: MapResult) -> list[dict]:
    """Per-edge chi2 and normalized residuals (y - m) / (s sigma) at the MAP."""
    s = math.exp(mp.log_s)
    out = []
    for e, (m, _) in enumerate(lik.per_edge(mp.theta)):
        r = (lik.edges.y[e] - m) / (s * lik.edges.sigma[e])
        out.append({"capture": lik.edges.capture[e], "edge": lik.edges.edge_index[e],
                    "distance_m": float(lik.edges.distance_m[e]),
                    "f_number": float(lik.edges.camera.f_numbers[lik.edges.f_index[e]]),
                    "chi2": float(np.sum(r * r)), "n_samples": int(r.size),
                    "shift_px": float(lik.shifts[e]), "normalized": r})
    return out


def energy_halfwidth(x_px, lsf, fraction: float = 0.995) -> float:
    """Half-width |x| outside which at most (1 - fraction) / 2 of the LSF's area lies on
    each side, plus 1 px of margin."""
    x_px, lsf = np.asarray(x_px, float), np.asarray(lsf, float)
    cum = np.cumsum(lsf * np.gradient(x_px))
    cum /= cum[-1]
    tail = (1.0 - fraction) / 2.0
    lo = x_px[np.searchsorted(cum, tail)]
    hi = x_px[min(np.searchsorted(cum, 1.0 - tail), x_px.size - 1)]
    return float(max(abs(lo), abs(hi))) + 1.0


def measured_table(lik: Likelihood, theta) -> MeasuredTable:
    """The `measured` model: per setting the mean OTF (eq. 74-77) of its edges, each centred
    by its fitted offset; every edge's OTF is kept for the bootstrap posterior."""
    ed = lik.edges
    keys = list(zip(np.round(ed.distance_m, 9), ed.f_index))
    s_keys = list(zip(lik.s_distance, lik.s_f_index))
    setting = np.array([s_keys.index(k) for k in keys])
    edge_otf = np.array([lsf_to_otf(ed.x[e] - lik.shifts[e], ed.y[e], MEASURED_RHO)
                         for e in range(ed.n_edges)])
    n = len(s_keys)
    otf = np.array([edge_otf[setting == s].mean(axis=0) for s in range(n)])
    # Support from where the energy is, not from the measurement strip (which is 2.25 R
    # wide so as to see the whole blur): the median over a setting's edges resists noise.
    halfwidth = np.array([energy_halfwidth(ed.x[e] - lik.shifts[e], ed.y[e])
                          for e in range(ed.n_edges)])
    support = np.array([float(np.median(halfwidth[setting == s])) for s in range(n)])
    f_eff = np.where(lik.s_f_index == 0, theta[2], theta[3])
    return MeasuredTable(lik.s_distance.copy(), f_eff, MEASURED_RHO.copy(), otf, support,
                         edge_otf, setting)


def fit_file(measurements_path, output_path, model="auto", n_walkers=16, n_steps=2500, seed=0,
             global_algorithm="GN_CRS2_LM", local_algorithm="LN_BOBYQA", wavelength_m=None,
             plots_dir=None, command_line="", progress=True) -> FitOutput:
    """`dfdcal fit`: read measurements.h5, fit, write psf.h5 atomically (and the plots)."""
    from dfdcal.io.measurements import read_measurements
    from dfdcal.io.psffile import write_psf_file

    ms = read_measurements(measurements_path)
    out = fit_measurements(ms, model, n_walkers, n_steps, seed, global_algorithm, local_algorithm,
                           wavelength_m, progress, source=str(measurements_path))
    write_psf_file(output_path, out.record, measurements_path, command_line)
    if plots_dir is not None:
        from dfdcal.plots.fit import write_plots

        out.report.append("plots: " + ", ".join(str(p) for p in write_plots(out, plots_dir)))
    return out


# --- synthetic measurements (tests, benchmarks) ----------------------------------------------

def simulate_measurements(lens, distances_m, nominal: Camera | None = None, edges_per_capture=8,
                          noise=0.002, shift_sd_px=0.03, seed=0):
    """A MeasurementSet whose LSFs come straight from ``lens`` (lens.psf(d, f).lsf(x, angle))
    plus Gaussian noise of known lsf_sigma: noise * sqrt(0.5 + ESF), larger on the bright
    side as for photon noise. Half the edges are near-vertical (normal ~5 deg), half
    near-horizontal (~95 deg); each has a random centre offset of sd ``shift_sd_px``.
    ``nominal`` is the camera written to the set (default: the lens's own camera)."""
    from dfdcal.io.measurements import CaptureMeasurement, EdgeMeasurement, MeasurementSet

    rng = np.random.default_rng(seed)
    cam = lens.camera
    nominal = nominal or cam
    ms = MeasurementSet(camera=nominal, chart_id="synthetic")
    for fi, f in enumerate(cam.f_numbers):
        for d in distances_m:
            R = abs(float(cam.blur_radius_px(d, f)))
            half = np.ceil(2.5 * R + 6.0)
            x = np.arange(-half, half + 0.125, 0.25)
            psf = lens.psf(d, f)
            cap = CaptureMeasurement(f"d{d:.4f}_f{nominal.f_numbers[fi]:g}", float(d),
                                     float(nominal.f_numbers[fi]), 4, [])
            for k in range(edges_per_capture):
                angle = (5.0 if k % 2 == 0 else 95.0) + rng.normal(0, 1.0)
                shift = rng.normal(0, shift_sd_px)
                true = psf.lsf(x - shift, np.radians(angle))
                esf = np.cumsum(true) * 0.25
                sigma = noise * np.sqrt(0.5 + np.clip(esf, 0, 1))
                y = true + sigma * rng.normal(size=x.size)
                cap.edges.append(EdgeMeasurement(
                    x, y, sigma, esf, np.zeros(1), np.ones(1), angle, (0.0, 0.0),
                    "vertical" if k % 2 == 0 else "horizontal"))
            ms.captures.append(cap)
    return ms
