"""psf.h5: the artifact of `dfdcal fit`, read by `dfdcal build-table` (docs/fit.md).

This module is the only place that reads or writes the format. Layout (format_version 1.2)::

    /   attrs: format="dfdcal-psf", format_version, dfdcal_version, family,
               chosen_by ("auto: highest leave-one-distance-out elpd" | "user"), param_names (JSON),
               family_config (JSON, e.g. {"wavelength_m": 5.5e-07}),
               nominal_camera (JSON: focal_length_m, focus_distance_m, pixel_pitch_m, f_numbers),
               measurements_sha256, measurements_path, command_line, created_utc, warnings (JSON),
               measurements_content_sha256 (1.1), content_sha256 (1.1)
    /capture                (1.1) the capture settings of the measurements (dfdcal.io.settings)
    /map                    dataset (d,): MAP of the physical parameters (param_names order);
                            attrs: noise_scale, log_likelihood, log_posterior
    /posterior/samples      dataset (n, d): thinned posterior samples of the physical parameters
    /posterior/noise_scale  dataset (n,)
    /posterior/log_prob     dataset (n,)
    /diagnostics            attrs: sampler, n_walkers, n_steps, burn_in, thin, seed,
                            acceptance_fraction, converged (bool), message,
                            global_algorithm, local_algorithm, map_evaluations, seconds;
                            datasets tau (d+1,), ess (d+1,) (last entry: log noise scale)
    /comparison             datasets family (str), n_params, log_likelihood, bic, delta_bic, waic;
                            (1.1, optional) elpd_loo, se_elpd_loo, delta_elpd, se_delta_elpd,
                            max_pareto_k, n_refits per family, distances_m (G,) and
                            elpd_by_distance (families, G): the leave-one-distance-out score
                            (dfdcal.fit.compare); attrs loo_method (JSON list per family)
    /residuals              datasets capture (str), edge (int), distance_m, f_number, chi2,
                            n_samples, shift_px; group /residuals/normalized/<i> per-edge
                            (y - model) / (s * lsf_sigma) at the MAP
    /measured               datasets distances_m, f_numbers, rho, otf (n, K), support_px (n,),
                            edge_otf (E, K), edge_setting (E,): the measured LSFs of every
                            setting as OTFs; the model of family "measured", the misfit
                            evidence of a parametric one (dfdcal.table.depth_sigma)
    /smooth                 (1.2, family "smooth" only) datasets distances_m (n,), f_index (n,),
                            f_numbers (n,), nu (J,), rho (K,), lam (2,), support_px (n,),
                            weight (n, J), edge_otf (E, J), edge_setting (E,),
                            cv_lambdas (L,), cv_chi2 (2, L) (the leave-one-distance-out
                            score of each: the held-out squared depth error, m^2, summed
                            over the interior distances; older files: the LSFs' chi2)

For the `measured` family, ``map`` holds the camera (focal length, focus distance, f-numbers)
used to interpolate in the blur-radius domain and posterior draws are bootstrap resamples
of the edges of every setting. For `smooth` (dfdcal.fit.smooth) ``map`` holds the MAP of
the parametric family named by family_config ``camera_family`` (with that family's settings):
its camera defines the reduced frequency and its OTF is the model above Nyquist
(dfdcal.optics.surface.blend_high_band; a file whose ``map`` holds the camera only keeps
the surface over the whole band); the surfaces are refitted on read from the edges'
reduced OTFs, the weights and the stored penalties, and posterior draws refit bootstrap
resamples of the edges of every setting with them.

Every dataset is chunked with Fletcher-32 and the root ``content_sha256`` covers every
object (docs/table-format.md sec. 5.1); both are verified on read. 1.0 files (without
/capture and hashes) and 1.1 files (without /smooth) are still read.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from dfdcal import __version__
from dfdcal.errors import InputError
from dfdcal.io import camera as camera_codec
from dfdcal.io.atomic import atomic_path
from dfdcal.io.format import check_content, check_version, dataset, seal, utc_now
from dfdcal.io.h5read import H5Reader
from dfdcal.io.settings import CaptureSettings
from dfdcal.optics.camera import Camera
from dfdcal.optics.families import (FAMILY_NAMES, MeasuredLens, family_lens, get_family,
                                    param_names)
from dfdcal.optics.surface import SmoothLens, fit_surface

FORMAT = "dfdcal-psf"
FORMAT_VERSION = "1.2"


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class MeasuredTable:
    """The data of the `measured` model (see :class:`dfdcal.optics.families.MeasuredLens`)."""

    distances_m: np.ndarray
    f_numbers: np.ndarray          # effective f-number of each setting
    rho: np.ndarray
    otf: np.ndarray                # (n, K) mean over the setting's edges
    support_px: np.ndarray
    edge_otf: np.ndarray           # (E, K) every used edge, for the bootstrap
    edge_setting: np.ndarray       # (E,) setting index of each edge


#: The per-family columns of /comparison besides ``family``.
COMPARISON_COLUMNS = ("n_params", "log_likelihood", "bic", "delta_bic", "waic", "elpd_loo",
                      "se_elpd_loo", "delta_elpd", "se_delta_elpd", "max_pareto_k", "n_refits")
#: The datasets of /measured, one per MeasuredTable field.
MEASURED_FIELDS = tuple(MeasuredTable.__dataclass_fields__)


@dataclass
class SmoothTable:
    """The data of the `smooth` model (dfdcal.fit.smooth, dfdcal.optics.surface)."""

    distances_m: np.ndarray        # (n,) calibration settings
    f_index: np.ndarray            # (n,) 0: f_number_1, 1: f_number_2
    f_numbers: np.ndarray          # (n,) effective f-number of each setting
    nu: np.ndarray                 # (J,) reduced frequency rho * w
    rho: np.ndarray                # (K,) band of the lens's tabulated OTFs
    lam: np.ndarray                # (2,) penalty chosen per aperture
    support_px: np.ndarray         # (n,)
    weight: np.ndarray             # (n, J) inverse variance of each setting's mean
    edge_otf: np.ndarray           # (E, J) every used edge's OTF at rho = nu / w
    edge_setting: np.ndarray       # (E,)
    cv_lambdas: np.ndarray         # (L,) candidate penalties
    cv_chi2: np.ndarray            # (2, L) their leave-one-distance-out score

    def means(self, rows=None) -> np.ndarray:
        """Per setting the mean of its edges (``rows``: a resample of edge indices)."""
        rows = np.arange(len(self.edge_setting)) if rows is None else rows
        s = self.edge_setting[rows]
        return np.array([self.edge_otf[rows[s == i]].mean(axis=0)
                         for i in range(len(self.distances_m))])


#: The datasets of /smooth, one per SmoothTable field.
SMOOTH_FIELDS = tuple(SmoothTable.__dataclass_fields__)


@dataclass
class PSFRecord:
    """Everything `dfdcal fit` stores; written by :func:`write_psf_file`."""

    family: str
    param_names: tuple[str, ...]
    map_theta: np.ndarray
    noise_scale: float
    nominal_camera: Camera
    family_config: dict = field(default_factory=dict)
    chosen_by: str = "user"
    log_likelihood: float = float("nan")
    log_posterior: float = float("nan")
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    sample_noise_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sample_log_prob: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diagnostics: dict = field(default_factory=dict)
    comparison: list[dict] = field(default_factory=list)
    residuals: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    measured: MeasuredTable | None = None
    smooth: SmoothTable | None = None
    #: the held-out calibration distances of the comparison's elpd_by_distance
    comparison_distances_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the settings of the captures fitted (None: unknown, e.g. from a 1.0 measurements file)
    capture: CaptureSettings | None = None
    #: content hash of the measurements.h5 fitted ("" when there is none)
    measurements_content_sha256: str = ""


def _strings(values):
    """Fixed-length UTF-8 byte strings: variable-length strings cannot carry Fletcher-32."""
    b = [str(v).encode("utf-8") for v in values]
    return np.array(b, dtype=f"S{max([1] + [len(x) for x in b])}")


def write_psf_file(path, rec: PSFRecord, measurements_path=None, command_line: str = "") -> None:
    """Write ``rec`` atomically (temporary file + rename), with provenance."""
    sha = sha256_file(measurements_path) if measurements_path else ""
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(
            format=FORMAT, format_version=FORMAT_VERSION, dfdcal_version=__version__,
            family=rec.family, chosen_by=rec.chosen_by, param_names=json.dumps(list(rec.param_names)),
            family_config=json.dumps(rec.family_config), nominal_camera=json.dumps(camera_codec.to_dict(rec.nominal_camera, f_numbers="list")),
            measurements_sha256=sha, measurements_path=str(measurements_path or ""),
            command_line=command_line, warnings=json.dumps(rec.warnings),
            created_utc=utc_now(), measurements_content_sha256=rec.measurements_content_sha256)
        if rec.capture is not None:
            f.create_group("capture").attrs.update(rec.capture.to_attrs())
        m = dataset(f, "map", rec.map_theta, float)
        m.attrs.update(noise_scale=rec.noise_scale, log_likelihood=rec.log_likelihood,
                       log_posterior=rec.log_posterior)
        post = f.create_group("posterior")
        dataset(post, "samples", np.asarray(rec.samples, float).reshape(-1, len(rec.param_names)))
        dataset(post, "noise_scale", rec.sample_noise_scale, float)
        dataset(post, "log_prob", rec.sample_log_prob, float)
        diag = f.create_group("diagnostics")
        for key, value in rec.diagnostics.items():
            if isinstance(value, (list, tuple, np.ndarray)):
                dataset(diag, key, value, float)
            else:
                diag.attrs[key] = "" if value is None else value
        comp = f.create_group("comparison")
        if rec.comparison:
            dataset(comp, "family", _strings(r["family"] for r in rec.comparison))
            for key in COMPARISON_COLUMNS:
                dataset(comp, key, [r.get(key, np.nan) for r in rec.comparison], float)
            if "elpd_by_distance" in rec.comparison[0]:
                dataset(comp, "elpd_by_distance",
                        np.array([r["elpd_by_distance"] for r in rec.comparison], float))
                dataset(comp, "distances_m", np.asarray(rec.comparison_distances_m, float))
                comp.attrs["loo_method"] = json.dumps([r.get("loo_method", "")
                                                       for r in rec.comparison])
        res = f.create_group("residuals")
        if rec.residuals:
            dataset(res, "capture", _strings(r["capture"] for r in rec.residuals))
            for key in ("edge", "distance_m", "f_number", "chi2", "n_samples", "shift_px"):
                dataset(res, key, [r[key] for r in rec.residuals], float)
            norm = res.create_group("normalized")
            for i, r in enumerate(rec.residuals):
                dataset(norm, str(i), r["normalized"], float)
        if rec.measured is not None:
            g = f.create_group("measured")
            for key, value in rec.measured.__dict__.items():
                dataset(g, key, value)
        if rec.smooth is not None:
            g = f.create_group("smooth")
            for key, value in rec.smooth.__dict__.items():
                dataset(g, key, value)
        seal(f)


class PSFFile:
    """A read psf.h5. The API the table builder uses:

    ``camera``           MAP camera (fitted F, focus distance, effective f-numbers)
    ``nominal_camera``   the camera of the measurements file (manifest values)
    ``family``           model family name
    ``source_sha256``    sha256 of the psf.h5 file itself
    ``content_sha256``   its content hash (stored in 1.1, computed for a 1.0 file)
    ``capture``          the capture settings (CaptureSettings), None for a 1.0 file
    ``lens``             the MAP lens (dfdcal.optics.lens protocol; psf() takes nominal or
                         effective f-numbers)
    ``posterior_lenses(m, seed)``  m lenses drawn from the posterior samples
    """

    def __init__(self, path):
        """Read ``path`` (use :func:`read_psf_file`)."""
        self.path = Path(path)
        with H5Reader(self.path, "pass the psf.h5 written by `dfdcal fit`") as r:
            self._read(r)
            # hashed after the guarded open: a FIFO or device is refused, never read
            self.source_sha256 = sha256_file(self.path)
            self.lens = self._lens(self.map_theta)

    def _read(self, r: H5Reader) -> None:
        """Every object of the format through the checked accessors of dfdcal.io.h5read."""
        f = r.file
        a = r.attrs(f)
        check_version(self.path, a, FORMAT, FORMAT_VERSION, "dfdcal fit")
        self.family = r.value(a, "family", "/", "text")
        self.chosen_by = r.value(a, "chosen_by", "/", "text", "")
        self.param_names = tuple(str(n) for n in r.value(a, "param_names", "/", "json"))
        self.family_config = r.value(a, "family_config", "/", "json")
        self.nominal_camera = camera_codec.from_dict(r.value(a, "nominal_camera", "/", "json"))
        self.measurements_sha256 = r.value(a, "measurements_sha256", "/", "text")
        self.measurements_content_sha256 = r.value(a, "measurements_content_sha256", "/",
                                                   "text", "")
        group = r.get(f, "capture", required=False)
        self.capture = None if group is None else CaptureSettings.from_attrs(r.attrs(group))
        self.command_line = r.value(a, "command_line", "/", "text")
        self.dfdcal_version = r.value(a, "dfdcal_version", "/", "text")
        self.warnings = r.value(a, "warnings", "/", "json", [])
        self.map_theta = r.floats(f, "map", ndim=1)
        self.noise_scale = float(r.value(r.attrs(r.get(f, "map", h5py.Dataset)), "noise_scale",
                                         "/map", "number"))
        post = r.get(f, "posterior")
        self.samples = r.floats(post, "samples", ndim=2)
        self.sample_noise_scale = r.floats(post, "noise_scale", ndim=1)
        d = len(self.param_names)
        if self.map_theta.shape != (d,) or self.samples.shape[1] != d:
            r.fail("/map", f"/map {self.map_theta.shape} and /posterior/samples "
                   f"{self.samples.shape} MUST have one column per parameter ({d})")
        diag = r.get(f, "diagnostics")
        self.diagnostics = dict(r.attrs(diag))
        self.diagnostics.update({k: r.floats(diag, k) for k in r.names(diag)})
        comp = r.get(f, "comparison")
        names = r.names(comp)
        self.comparison = []
        self.comparison_distances_m = (r.floats(comp, "distances_m", ndim=1)
                                       if "distances_m" in names else np.zeros(0))
        if "family" in names:
            cols = {k: r.floats(comp, k, ndim=1) for k in names
                    if k not in ("family", "distances_m", "elpd_by_distance")}
            fams = np.atleast_1d(r.data(comp, "family", kinds="S"))
            self.comparison = [{"family": fam.decode() if isinstance(fam, bytes) else str(fam),
                                **{k: float(v[i]) for k, v in cols.items()}}
                               for i, fam in enumerate(fams)]
            if "elpd_by_distance" in names:
                by = r.floats(comp, "elpd_by_distance", ndim=2)
                methods = r.value(r.attrs(comp), "loo_method", "/comparison", "json", [])
                if by.shape != (len(fams), len(self.comparison_distances_m)):
                    r.fail("/comparison", f"/comparison/elpd_by_distance {by.shape} MUST be "
                           "(families, distances_m)")
                for i, row in enumerate(self.comparison):
                    row["elpd_by_distance"] = by[i]
                    row["loo_method"] = methods[i] if i < len(methods) else ""
        res = r.get(f, "residuals")
        self.residuals = {k: r.data(res, k, kinds="fiuS") for k in r.names(res)
                          if isinstance(r.get(res, k, (h5py.Dataset, h5py.Group)), h5py.Dataset)}
        g = r.get(f, "measured", required=False)
        self.measured = (None if g is None else
                         MeasuredTable(**{k: np.asarray(r.data(g, k)) for k in MEASURED_FIELDS}))
        g = r.get(f, "smooth", required=False)
        self.smooth = (None if g is None else
                       SmoothTable(**{k: np.asarray(r.data(g, k)) for k in SMOOTH_FIELDS}))
        if self.family == "smooth" and self.smooth is None:
            r.fail("/smooth", "a `smooth` model MUST store /smooth (re-run `dfdcal fit`)")
        # last: a malformed object is named by the checks above, a changed one by the hash
        self.content_sha256 = check_content(self.path, f, "dfdcal fit")

    @property
    def camera(self) -> Camera:
        return self.lens.camera

    def _lens(self, theta, measured: MeasuredTable | None = None):
        pitch = self.nominal_camera.pixel_pitch_m
        nominal = self.nominal_camera.f_numbers
        if self.family not in ("measured", "smooth"):
            family = get_family(self.family, **self.family_config)
            return family_lens(family, theta, pitch, nominal)
        F, Df, f1, f2 = (float(v) for v in theta[:4])
        camera = Camera(F, Df, pitch, (f1, f2))
        if self.family == "smooth":
            return self._smooth_lens(camera, self.smooth.means() if measured is None else measured)
        t = measured or self.measured
        return MeasuredLens(camera, t.distances_m, t.f_numbers, t.rho, t.otf, t.support_px,
                            nominal)

    def _smooth_lens(self, camera: Camera, means) -> SmoothLens:
        """The surfaces of both apertures through the settings' mean reduced OTFs ``means``."""
        t = self.smooth
        u = 1.0 / t.distances_m
        surfaces = tuple(fit_surface(u[t.f_index == a], means[t.f_index == a],
                                     t.weight[t.f_index == a], float(t.lam[a]), t.nu)
                         for a in (0, 1))
        return SmoothLens(camera, surfaces, t.rho, t.distances_m, t.f_index, t.support_px,
                          self.nominal_camera.f_numbers, high_band=self._camera_family_lens())

    def _camera_family_lens(self):
        """The `smooth` model's parametric family at its MAP (family_config camera_family and
        its settings, map the family's whole vector): the OTF above Nyquist
        (dfdcal.optics.surface.blend_high_band). None for a file that stores the camera
        only (written before the blend)."""
        config = dict(self.family_config)
        name = config.pop("camera_family", None)
        if name is None or name not in FAMILY_NAMES:
            return None
        family = get_family(name, **config)
        if len(self.map_theta) != len(param_names(family)):
            return None
        return family_lens(family, self.map_theta, self.nominal_camera.pixel_pitch_m,
                           self.nominal_camera.f_numbers)

    def measured_lens(self, table: MeasuredTable | None = None):
        """The measured LSFs of every calibration setting (/measured, or ``table``) as a
        MeasuredLens with the MAP camera: what the lens did at the calibration distances,
        against which a parametric model's misfit is judged (dfdcal.table.depth_sigma);
        None if absent."""
        if self.measured is None:
            return None
        F, Df, f1, f2 = (float(v) for v in self.map_theta[:4])
        t = table or self.measured
        return MeasuredLens(Camera(F, Df, self.nominal_camera.pixel_pitch_m, (f1, f2)),
                            t.distances_m, t.f_numbers, t.rho, t.otf, t.support_px,
                            self.nominal_camera.f_numbers)

    def measured_resamples(self, m: int, seed: int = 0) -> list:
        """``m`` bootstrap resamples of the edges of every calibration setting, as measured
        lenses (:meth:`measured_lens`): the spread of the measured LSFs' mean."""
        rng = np.random.default_rng(seed)
        return [self.measured_lens(self._bootstrap(rng)) for _ in range(m)]

    def posterior_lenses(self, m: int, seed: int = 0) -> list:
        """``m`` lenses from the posterior: random thinned MCMC samples (parametric families),
        or bootstrap resamples of each setting's edges (`measured`; `smooth` refits its
        surfaces to them with the stored penalties and weights). Reproducible by ``seed``."""
        rng = np.random.default_rng(seed)
        if self.family == "measured":
            return [self._lens(self.map_theta, self._bootstrap(rng)) for _ in range(m)]
        if self.family == "smooth":
            return [self._lens(self.map_theta, self.smooth.means(self._resample(rng)))
                    for _ in range(m)]
        if len(self.samples) == 0:
            raise InputError(f"{self.path}: no posterior samples stored (fit was run with "
                             "--steps 0); re-run `dfdcal fit` with sampling")
        idx = rng.choice(len(self.samples), size=m, replace=m > len(self.samples))
        return [self._lens(self.samples[i]) for i in idx]

    def _resample(self, rng) -> np.ndarray:
        """Edge indices of a bootstrap resample within every setting of /smooth."""
        t = self.smooth
        return np.concatenate([rng.choice(rows, size=rows.size) for rows in
                               (np.flatnonzero(t.edge_setting == s)
                                for s in range(len(t.distances_m))) if rows.size])

    def _bootstrap(self, rng) -> MeasuredTable:
        t = self.measured
        otf = t.otf.copy()
        for s in range(len(t.distances_m)):
            rows = np.flatnonzero(t.edge_setting == s)
            if rows.size:
                otf[s] = t.edge_otf[rng.choice(rows, size=rows.size)].mean(axis=0)
        return MeasuredTable(t.distances_m, t.f_numbers, t.rho, otf, t.support_px, t.edge_otf,
                             t.edge_setting)


def read_psf_file(path) -> PSFFile:
    """Open a psf.h5 written by `dfdcal fit`; InputError names the file and what is wrong
    (one line: unreadable, wrong format or version, content hash or Fletcher-32 checksum
    failing, missing or malformed objects; hostile files are refused from their metadata)."""
    return PSFFile(path)
