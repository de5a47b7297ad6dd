"""Settings and results of the idealised explorer: :class:`ExploreConfig`, :class:`ExploreResult`,
the strategy and model names, and the limits every run is checked against.

Re-exported by :mod:`jaxgpis.sim.kinematic` (import them from there).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import metrics, priors
from jaxgpis.gpis import GPISParams, GPISState
from jaxgpis.numerics import check_number, check_vector, pad_rows

__all__ = [
    "MAX_RESOLUTION",
    "MAX_ROWS",
    "MIN_SPACING",
    "MODELS",
    "ModelSpec",
    "RECOMMENDED_MODEL",
    "RECOMMENDED_STRATEGY",
    "REFERENCE_DIAGONAL",
    "STRATEGIES",
    "ExploreConfig",
    "ExploreResult",
    "model_params",
    "model_spec",
    "scale_params",
    "SizeMismatchWarning",
    "size_mismatch",
]

STRATEGIES = (
    "greedy",
    "global",
    "global_touch",
    "random_probe",
    "active_probe",
    "greedy_global",
    "coverage",
    "level_set",
)
MODELS = ("paper", "prior", "free", "prior_free", "multiscale", "sensed")
#: the best configuration measured by ``benchmarks/shapes.py`` (8 objects x 3 seeds x 4 m; its
#: targets are checked for it): what ``kinematic.explore(shape)`` runs when no strategy is named
RECOMMENDED_MODEL = "prior"
RECOMMENDED_STRATEGY = "global"
#: the bounding-box diagonal (m) of the objects the default lengths are made for (the paper's
#: box); ``explore`` warns when an object is more than twice or less than half of it times
#: ``ExploreConfig.length_unit``
REFERENCE_DIAGONAL = 0.75


class SizeMismatchWarning(UserWarning):
    """``explore``'s warning that an object does not fit its config's lengths
    (:func:`size_mismatch`); its own category, so a caller that says it otherwise (the CLI)
    can filter it."""


def size_mismatch(diagonal: float, length_unit: float = 1.0) -> float | None:
    """``diagonal / (REFERENCE_DIAGONAL * length_unit)`` where an object of this bounding-box
    diagonal (m) is more than twice or less than half the size the lengths are made for, else
    None (it fits)."""
    ratio = float(diagonal) / (REFERENCE_DIAGONAL * float(length_unit))
    return None if 0.5 <= ratio <= 2.0 else ratio


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """What a surface model name means (see ``ExploreConfig.model``).

    Attributes:
        params: the GPIS hyperparameters it runs with (for ``"prior"``: after the switch).
        start_params: the hyperparameters before the first prior fit (the same as ``params``
            unless the model switches kernels at the first fit, as ``"prior"`` does).
        prior: whether a superquadric prior mean is fitted to the contacts.
        free_offsets: distances (m) along the sensed contact normal at which every contact also
            records a free-space point (the probe's tip and shaft; empty: none).
        distance_labels: free-space points are labelled with the saturated distance
            ``tanh(free_slope * d)`` (``d``: their distance from the contact they were sensed
            at; a distance-valued GPIS, cf. Log-GPIS) instead of the paper's ``1``.
        prior_max_cost: a superquadric fit is used only if its robust cost per contact
            (``PriorParams.cost``, m^2) is at most this: the shape must explain the contacts.
        prior_max_free_inside: ... and at most this fraction of the free-space rows of the
            model lie inside it (more than 5 mm): the shape must not fill space the probe has
            been in (a torus's hole, a bowl's cavity). A rejected fit leaves (or puts back) the
            constant prior mean.
        switch_without_prior: switch from ``start_params`` to ``params`` at the first fit
            even when it is rejected (with the constant prior mean); otherwise the model waits
            for an accepted fit.
        keep_prior_on_reject: a rejected re-fit keeps the last accepted prior (instead of
            putting back the constant prior mean).
        switch_when_contradicted: switch at a rejected first fit (as ``switch_without_prior``)
            when more than this fraction of the free space the sensor has seen lies inside the
            start model's own estimate (posterior mean below 0): the start GP then contradicts
            its own evidence (the paper's IMQ on a bowl, whose heavy tails put the zero level
            set around the whole workspace once it holds some hundred contacts); ``1``: never
            (every model; measured for ``"prior"`` at 0.05, 8 m: the bowl 46.5 -> 24.2 %, but
            the torus's IMQ contradicts its free space as much (31 % on seed 4, which went
            2.3 -> 15.2 %), so it is not the default;
            ``benchmarks/results/shapes_8m_contradicted_switch.jsonl``).
        normals, normal_magnitude: the normal observations the model records at every contact
            (``ExploreConfig.normals``, ``normal_magnitude``) when the config leaves them at
            their defaults; None: the config's.
        length_unit: the model's unit of length relative to the paper's scale (the 0.75 m
            diagonal box): every length above is already multiplied by it (:meth:`scaled`), and
            the prior fit's tolerances (:attr:`prior_fit_scale`, the 5 mm of
            :meth:`free_inside`) follow it.
    """

    params: GPISParams
    start_params: GPISParams
    prior: bool = False
    free_offsets: tuple = ()
    distance_labels: bool = False
    prior_max_cost: float = math.inf
    prior_max_free_inside: float = 1.0
    switch_without_prior: bool = False
    keep_prior_on_reject: bool = False
    switch_when_contradicted: float = 1.0
    normals: str | None = None
    normal_magnitude: float | None = None
    length_unit: float = 1.0

    def scaled(self, factor: float) -> ModelSpec:
        """The same model for an object ``factor`` times the size: kernel length scales,
        free-space offsets and the prior's cost scale multiply by ``factor``, gradients
        (``normal_magnitude``) divide by it, and the noise follows the kernel's amplitude
        (:func:`scale_params`), so that a run on the scaled object with a scaled config
        (``ExploreConfig.scaled``) is the same run in other units."""
        f = check_number(factor, "ModelSpec.scaled: factor", lo=0.0, lo_open=True)
        if f == 1.0:
            return self
        return dataclasses.replace(
            self,
            params=scale_params(self.params, f),
            start_params=scale_params(self.start_params, f),
            free_offsets=tuple(d * f for d in self.free_offsets),
            prior_max_cost=self.prior_max_cost * f * f,
            normal_magnitude=None if self.normal_magnitude is None else self.normal_magnitude / f,
            length_unit=self.length_unit * f,
        )

    @property
    def prior_fit_scale(self) -> float:
        """The Cauchy scale (m) of the superquadric fit's contact residuals
        (:func:`jaxgpis.priors.fit_prior`'s ``scale``): 2 cm at the paper's scale."""
        return PRIOR_FIT_SCALE * self.length_unit

    def free_inside(self, prior: priors.PriorParams, free) -> float:
        """Fraction of the ``(k, 3)`` free-space points ``free`` more than 5 mm (times
        ``length_unit``) inside the prior's superquadric (0 for none)."""
        F = np.asarray(free, np.float64).reshape(-1, 3)
        if len(F) == 0:
            return 0.0
        k = len(F)
        pad, _ = pad_rows(F, 64)  # few compiled sizes
        d = np.asarray(_radial(prior, jnp.asarray(pad, prior.center.dtype)))[:k]
        return float(np.mean(d < -0.005 * self.length_unit))

    def accepts(self, prior: priors.PriorParams, free) -> bool:
        """Whether a fitted prior is used: the fit succeeded (``weight > 0``), its cost per
        contact is at most ``prior_max_cost`` and at most ``prior_max_free_inside`` of the
        free-space points ``free`` lie inside it (:meth:`free_inside`)."""
        if float(prior.weight) == 0.0 or not float(prior.cost) <= self.prior_max_cost:
            return False
        if self.prior_max_free_inside >= 1.0:
            return True
        return self.free_inside(prior, free) <= self.prior_max_free_inside


def model_spec(model: str) -> ModelSpec:
    """The :class:`ModelSpec` of a surface model name.

    * ``"paper"``: the paper's GPIS (constant prior mean 1, IMQ ``l = 0.2``, ``sigma_n = 0.3``),
      free space labelled 1.
    * ``"prior"``: the paper's GPIS until the first accepted superquadric prior fit, then a
      Matern-5/2 (``l = 0.1``, ``sigma_n = 0.1``) residual GP on that prior. A fit is accepted
      only if at most 2 % of the free space the sensor has seen (the path off the surface, the
      points out along the sensed contact normals, the model's free rows) lies inside it: a
      superquadric that fills a torus's hole is refused (measured on the torus, global, 4 m:
      13.6 % -> 7.1 % Hausdorff). A refused re-fit keeps the last accepted prior.
    * ``"free"``: a distance-valued GPIS: Matern-5/2 ``l = 0.1``, ``sigma_n = 0.1``, constant
      prior mean 1; every contact also records the free points 2, 5 and 10 cm out along its
      normal, and every free point (these, the approach, the touch approaches) is labelled
      ``tanh(10 d)`` by its distance ``d`` from the surface point it was sensed from.
    * ``"prior_free"``: the free-space rows and distance labels of ``"free"`` with the
      superquadric prior mean of ``"prior"``: the paper's kernel until the first prior fit
      (measured: before it, the short kernel on a constant prior has no inside and meshes to
      nothing), then the residual GP of ``"prior"``.
    * ``"sensed"``: everything the tactile sensor reports, for objects one primitive does not
      describe (thin walls, open cavities): the full sensed normal at every contact (gradient
      rows ``10 n``, ``gradient_noise = 1``), free points 2, 5, 10, 15 and 20 cm out along it
      (the probe's tip and shaft) labelled ``tanh(10 d)``; the paper's kernel (with
      ``gradient_noise = 1``) until ``prior_min_contacts``, whose long reach makes the
      strategies explore the whole object, then a Matern-5/2 ``l = 0.1``, ``sigma_n = 0.1`` GP
      with the gated superquadric prior of ``"prior"``, refused where it fills seen free space
      (a bowl's cavity) -- and dropped again when a later fit is refused (measured: a kept
      prior filled the bowl on one seed). 9 GP rows per contact. Measured on the upright bowl
      and the box (global, 4 m, 3 seeds): see the README.
    * ``"multiscale"`` (ours): the free-space rows and distance labels of ``"free"``; the paper's
      IMQ kernel (``l = 0.2``, ``sigma_n = 0.1``) until ``prior_min_contacts`` contacts, then
      the two-scale kernel :func:`jaxgpis.kernels.multiscale` (Matern-5/2 at ``l = 0.1`` plus an
      IMQ at ``0.3``) with a superquadric prior mean *only where it explains the data*: its cost
      per contact at most ``3e-5`` m^2 (about 5 mm RMS) and at most 2 % of the free rows inside
      it -- a box, a can or an apple get the shape, a torus, a bowl or a banana keep the
      constant prior and the kernel's two scales.
    """
    paper = GPISParams()
    residual = GPISParams(length_scale=0.1, noise=0.1, kernel="matern52")
    if model == "paper":
        return ModelSpec(paper, paper)
    if model == "prior":
        return ModelSpec(
            residual, paper, prior=True, prior_max_free_inside=0.02, keep_prior_on_reject=True
        )
    if model == "free":
        return ModelSpec(residual, residual, free_offsets=FREE_OFFSETS, distance_labels=True)
    if model == "prior_free":
        return ModelSpec(
            residual, paper, prior=True, free_offsets=FREE_OFFSETS, distance_labels=True
        )
    if model == "sensed":
        return ModelSpec(
            GPISParams(length_scale=0.1, noise=0.1, kernel="matern52", gradient_noise=1.0),
            GPISParams(gradient_noise=1.0),
            prior=True,
            free_offsets=SENSED_OFFSETS,
            distance_labels=True,
            prior_max_free_inside=0.02,
            switch_without_prior=True,
            normals="gradient",
            normal_magnitude=10.0,
        )
    if model == "multiscale":
        return ModelSpec(
            GPISParams(length_scale=0.1, noise=0.1, kernel="multiscale"),
            GPISParams(length_scale=0.2, noise=0.1),
            prior=True,
            free_offsets=FREE_OFFSETS,
            distance_labels=True,
            prior_max_cost=3e-5,
            prior_max_free_inside=0.02,
            switch_without_prior=True,
        )
    raise ValueError(f"unknown model {model!r}; use one of {MODELS}")


#: amplitude factor ``c(f)`` of each named kernel when its length scale is multiplied by ``f``:
#: ``k(f x, f x'; f l) = c(f) k(x, x'; l)`` (the paper's IMQ, eq. 7, has ``k(x, x) = 1 / l``)
_KERNEL_AMPLITUDE = {
    "imq": lambda f: 1.0 / f,
    "se": lambda f: 1.0,
    "matern52": lambda f: 1.0,
    "multiscale": lambda f: 1.0,
}


def scale_params(params: GPISParams, factor: float) -> GPISParams:
    """The hyperparameters of the same GP for an object ``factor`` times the size.

    With ``x -> f x`` and ``l -> f l`` a named kernel scales by its amplitude factor ``c(f)``
    (``1 / f`` for the paper's IMQ, 1 for the unit-amplitude kernels), so the noise variances
    scale by ``c`` too (``sigma_n -> sqrt(c) sigma_n``; a gradient component by
    ``sqrt(c) / f``): the posterior mean at ``f x`` is then the mean at ``x``, and the
    variance is ``c`` times it (the acquisitions only rank it, so every plan is the same).

    Raises:
        ValueError: for a callable kernel (its amplitude law is unknown).
    """
    f = check_number(factor, "scale_params: factor", lo=0.0, lo_open=True)
    if not isinstance(params.kernel, str) or params.kernel not in _KERNEL_AMPLITUDE:
        raise ValueError(
            f"scale_params: kernel {params.kernel!r} has no known amplitude law; scale its "
            "length_scale and noise yourself"
        )
    root_c = math.sqrt(_KERNEL_AMPLITUDE[params.kernel](f))
    return dataclasses.replace(
        params,
        length_scale=params.length_scale * f,
        noise=params.noise * root_c,
        gradient_noise=params.gradient_noise * root_c / f,
    )


def model_params(model: str) -> GPISParams:
    """The GPIS hyperparameters of a surface model (see ``ExploreConfig.model``)."""
    return model_spec(model).params


#: free-space offsets (m) along the contact normal of the distance-valued models
FREE_OFFSETS = (0.02, 0.05, 0.1)
#: ... and of ``"sensed"``: the tip and 20 cm of the probe's shaft
SENSED_OFFSETS = (0.02, 0.05, 0.1, 0.15, 0.2)
#: Cauchy scale (m) of the superquadric fit at the paper's scale (``ModelSpec.prior_fit_scale``)
PRIOR_FIT_SCALE = 0.02
#: ``ExploreConfig.normal_magnitude``'s default (a model's own replaces it only when left so)
NORMAL_MAGNITUDE = 5.0


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """Settings of an exploration run (defaults follow the paper where it says).

    Attributes:
        alpha: greedy step length (m), eq. 28.
        spacing: travel between two tactile samples (m).
        start_direction: ``(3,)`` direction in which the object is known to lie; the probe
            starts outside the object's bounds and moves along it. Default ``(-1, 0, -0.3)``.
        start_offset: lateral offset of the start ray from the object centre (m).
        free_min_distance: free-space samples are recorded only this far (m) from the surface.
        approach_length: touch probes record free space along this last stretch of approach.
        lift_cost: travel charged per lift-off/touch-down of the probing baselines (m).
        checkpoint: travel between metric evaluations (m). Observation only: it never changes
            the run (see ``retarget_distance`` for the re-planning of ``greedy_global``).
        checkpoints: explicit travel lengths (m) for the metric evaluations instead of a regular
            ``checkpoint`` spacing (e.g. ``(0.5, 1, 2, 4, 8)``); 0 is always recorded.
        mesh_resolution: grid cells per axis for the metric meshes.
        plan_resolution: grid cells per axis for planning meshes (global, active probe).
        t_star: fraction of each global path travelled before re-planning.
        min_horizon: shortest stretch travelled per global plan (m).
        retarget_ratio: greedy_global re-targets when V(probe) < ratio * max vertex variance.
        retarget_distance: greedy travel (m) between two re-target checks of greedy_global.
        u_threshold: stop when the uncertainty measure falls below it (None: budget only); it
            is evaluated at the metric checkpoints, so with it the checkpoints decide when a
            run stops (never where it goes).
        hausdorff_samples: samples of each surface for the Hausdorff distance.
        margin: metric/planning meshes cover the object's bounds plus this margin (m).
        normals: also record the surface normal at every contact (a sensor that measures
            normals, e.g. from the force direction): ``"none"`` (default, the paper),
            ``"tangent"`` (zero tangential derivatives, 2 extra GP rows per contact) or
            ``"gradient"`` (full gradient ``normal_magnitude * n``, 3 extra rows); see
            :func:`jaxgpis.add_normal`. The idealised sensor reads the true shape's normal.
            A model that senses normals (``"sensed"``) records its own mode
            (``ModelSpec.normals``) when this is left at ``"none"``.
        normal_magnitude: gradient length for ``normals="gradient"``.
        model: the surface model. ``"paper"``: the paper's GPIS (constant prior mean 1, IMQ
            ``l = 0.2``, ``sigma_n = 0.3``). ``"prior"``: a superquadric prior mean fitted to the
            contacts (:mod:`jaxgpis.priors`), re-fitted every ``prior_refit_distance`` metres of
            travel, with a short-range GP (Matern-5/2, ``l = 0.1``, ``sigma_n = 0.1``) on the
            residual, so untouched regions extrapolate the object instead of bulging.
            ``"free"`` and ``"prior_free"``: distance-valued models with the probe's free space
            along every contact normal. ``"sensed"``: the sensed normals and 20 cm of the
            probe's free shaft with the gated prior (thin walls, open cavities). See
            :func:`model_spec`.
        prior_refit_distance: travel (m) between two prior fits (its own schedule: metric
            checkpoints never trigger one).
        prior_min_contacts: contacts before the first prior fit (about 1 m of sliding); until
            then the ``"prior"`` model is the paper's GPIS (a superquadric fitted to one patch
            closes tightly around it, measured: worse than no prior).
        prior_offsets: the prior fit also keeps free-space points this far (m) outside every
            second contact along the sensed contact normal (the idealised sensor reads the true
            normal; a robot reads the force direction). They enter the fit only, not the GP.
        free_offsets: free-space points recorded with every contact, these distances (m) out
            along the sensed normal (the probe's tip and shaft); None: the model's
            (:func:`model_spec`), ``()``: none.
        free_slope: slope ``s`` (1/m) of the distance labels ``tanh(s d)`` of the models with
            ``distance_labels`` and of the superquadric prior mean (so labels and prior agree).
        length_unit: the model's unit of length relative to the paper's scale (objects of
            about 0.75 m diagonal): the named model's lengths (kernel length scales, free-space
            offsets, the prior fit's tolerances; :meth:`ModelSpec.scaled`) and the simulator's
            own distances (tabu radius of failed targets, the touch probes' ray) are multiplied
            by it. The other fields here are not: :meth:`scaled` scales them all at once, e.g.
            ``ExploreConfig().scaled(0.4)`` for a YCB object at its real size (the benchmark's
            are x2.5), with ``budget`` times 0.4 too.
    """

    alpha: float = 0.04
    spacing: float = 0.01
    start_direction: tuple = (-1.0, 0.0, -0.3)
    start_offset: tuple = (0.0, 0.0, 0.0)
    free_min_distance: float = 0.03
    approach_length: float = 0.10
    lift_cost: float = 0.20
    checkpoint: float = 0.25
    checkpoints: tuple | None = None
    mesh_resolution: int = 40
    plan_resolution: int = 32
    t_star: float = 0.5
    min_horizon: float = 0.05
    retarget_ratio: float = 0.5
    retarget_distance: float = 0.25
    u_threshold: float | None = None
    hausdorff_samples: int = 4000
    margin: float = 0.2
    normals: str = "none"
    normal_magnitude: float = NORMAL_MAGNITUDE
    model: str = "paper"
    prior_refit_distance: float = 0.25
    prior_min_contacts: int = 100
    prior_offsets: tuple = (0.02, 0.05)
    free_offsets: tuple | None = None
    free_slope: float = 10.0
    length_unit: float = 1.0

    #: the fields that are lengths (m), scaled by :meth:`scaled` (``normal_magnitude`` and
    #: ``free_slope`` are per metre: divided)
    LENGTH_FIELDS = (
        "alpha",
        "spacing",
        "start_offset",
        "free_min_distance",
        "approach_length",
        "lift_cost",
        "checkpoint",
        "checkpoints",
        "min_horizon",
        "retarget_distance",
        "margin",
        "prior_refit_distance",
        "prior_offsets",
        "free_offsets",
    )

    def scaled(self, factor: float) -> ExploreConfig:
        """This config for an object ``factor`` times the size: every length field
        (:attr:`LENGTH_FIELDS`) times ``factor``, the per-metre ones (``normal_magnitude``,
        ``free_slope``) divided by it, and ``length_unit`` times it (the model's and the
        simulator's own lengths). A run of ``explore(scaled_shape, budget=factor * b,
        config=cfg.scaled(factor))`` is then the run of budget ``b`` on the original shape in
        other units (measured: ``benchmarks/shapes.py --scale``; tested on the box); ``U``
        (eq. 8) scales with the kernel's amplitude (:func:`scale_params`), so a
        ``u_threshold`` is left to the caller.

        Raises:
            ValueError: ``factor`` not a positive finite number.
        """
        f = check_number(factor, "ExploreConfig.scaled: factor", lo=0.0, lo_open=True)

        def mul(v):
            if v is None:
                return None
            if isinstance(v, (tuple, list)):
                return tuple(float(x) * f for x in v)
            return float(v) * f

        changes = {name: mul(getattr(self, name)) for name in self.LENGTH_FIELDS}
        changes["normal_magnitude"] = self.normal_magnitude / f
        changes["free_slope"] = self.free_slope / f
        changes["length_unit"] = self.length_unit * f
        return dataclasses.replace(self, **changes)

    def __post_init__(self):
        c = functools.partial(_check, "ExploreConfig")
        c("alpha", self.alpha, lo=0.0, lo_open=True)
        try:
            c("spacing", self.spacing, lo=MIN_SPACING)
        except ValueError as e:
            raise ValueError(
                f"{e} (every metre of travel takes 1/spacing GP rows and the factor grows with "
                f"their square: a run is limited to MAX_ROWS = {MAX_ROWS} rows)"
            ) from None
        c("free_min_distance", self.free_min_distance, lo=0.0)
        c("approach_length", self.approach_length, lo=self.free_min_distance, lo_open=True)
        c("lift_cost", self.lift_cost, lo=0.0)
        c("checkpoint", self.checkpoint, lo=0.0, lo_open=True)
        if self.checkpoints is not None:
            if len(self.checkpoints) == 0:
                raise ValueError("ExploreConfig.checkpoints must be None or a non-empty tuple")
            for t in self.checkpoints:
                c("checkpoints[i]", t, lo=0.0)
        c("mesh_resolution", self.mesh_resolution, lo=4, hi=MAX_RESOLUTION, integer=True)
        c("plan_resolution", self.plan_resolution, lo=4, hi=MAX_RESOLUTION, integer=True)
        c("t_star", self.t_star, lo=0.0, hi=1.0, lo_open=True)
        c("min_horizon", self.min_horizon, lo=0.0, lo_open=True)
        c("retarget_ratio", self.retarget_ratio, lo=0.0, hi=1.0)
        c("retarget_distance", self.retarget_distance, lo=0.0, lo_open=True)
        if self.u_threshold is not None:
            c("u_threshold", self.u_threshold, lo=0.0)
        c("hausdorff_samples", self.hausdorff_samples, lo=10, hi=1_000_000, integer=True)
        c("length_unit", self.length_unit, lo=1e-4, hi=1e4)
        u = self.length_unit  # the bounds on lengths below scale with it
        c("margin", self.margin, lo=0.0, hi=10.0 * u)
        c("normal_magnitude", self.normal_magnitude, lo=0.0, lo_open=True)
        c("prior_refit_distance", self.prior_refit_distance, lo=0.0, lo_open=True)
        c("prior_min_contacts", self.prior_min_contacts, lo=4, integer=True)
        for d in self.prior_offsets:
            c("prior_offsets[i]", d, lo=0.0, lo_open=True, hi=1.0 * u)
        for d in self.free_offsets or ():
            c("free_offsets[i]", d, lo=0.0, lo_open=True, hi=1.0 * u)
        c("free_slope", self.free_slope, lo=0.0, lo_open=True, hi=1e4 / u)
        check_vector(self.start_direction, "ExploreConfig.start_direction", nonzero=True)
        check_vector(self.start_offset, "ExploreConfig.start_offset")
        if self.model not in MODELS:
            raise ValueError(f"ExploreConfig.model must be one of {MODELS}, got {self.model!r}")
        spec = self.spec
        # a model that senses normals records them unless the config asks for a mode itself
        if spec.normals is not None and self.normals == "none":
            object.__setattr__(self, "normals", spec.normals)
            if spec.normal_magnitude is not None and self.normal_magnitude == NORMAL_MAGNITUDE:
                object.__setattr__(self, "normal_magnitude", spec.normal_magnitude)
        if self.normals not in _NORMAL_MODES:
            raise ValueError(
                f"ExploreConfig.normals must be one of {sorted(_NORMAL_MODES)}, got "
                f"{self.normals!r}"
            )

    @property
    def spec(self) -> ModelSpec:
        """The :class:`ModelSpec` of ``model`` at ``length_unit``, with ``free_offsets``
        applied."""
        spec = model_spec(self.model).scaled(self.length_unit)
        if self.free_offsets is not None:
            spec = dataclasses.replace(spec, free_offsets=tuple(self.free_offsets))
        return spec

    def free_value(self, distance):
        """Label of a free-space point ``distance`` (m) from the surface (array-like)."""
        d = np.asarray(distance, float)
        if self.spec.distance_labels:
            return np.tanh(self.free_slope * d)
        return np.ones_like(d)

    @property
    def free_rows(self) -> tuple:
        """The static ``free`` tuple of :func:`jaxgpis.sim.ideal.observe_contact`."""
        offs = self.spec.free_offsets
        return tuple((float(d), float(self.free_value(d))) for d in offs)

    @property
    def rows_per_contact(self) -> int:
        """GP rows one contact sample takes (1 value + the normal rows + free-space rows)."""
        return _NORMAL_MODES[self.normals] + len(self.spec.free_offsets)


_NORMAL_MODES = {"none": 1, "tangent": 3, "gradient": 4}
MIN_SPACING = 1e-3  #: shortest sample spacing (m): 1 mm
MAX_RESOLUTION = 256  #: most grid cells per axis of a metric or planning mesh
MAX_ROWS = 16384  #: most GP rows of one run (a float64 factor of 2 GiB)


_radial = jax.jit(jax.vmap(priors.radial_distance, (None, 0)))


def _check(owner: str, name: str, value, **kw):
    return check_number(value, f"{owner}.{name}", **kw)


@dataclasses.dataclass
class ExploreResult:
    """Outcome of :func:`explore`; histories are recorded at every checkpoint.

    Attributes:
        strategy: the strategy name.
        status: ``"ok"``, ``"threshold"`` (stopped by ``u_threshold``), ``"stalled"`` (the
            strategy cannot move the probe any more, e.g. greedy at the maximum of a
            normal-finding acquisition, where the global re-plan has nowhere better to go) or
            ``"no_contact"``, or ``"no_surface"`` (the run went its way but its final model
            has no zero level set in the bounds: nothing to mesh, the metrics are NaN; seen
            with the paper's model after a few touches of a thin object, whose free-space
            rays lift the mean above zero everywhere), or ``"full"`` (the model reached
            ``MAX_ROWS`` rows before the budget was spent, so later samples were not recorded;
            below that the buffers grow, ``Run.ensure_room``).
        travel: ``(K,)`` travel (m) at the checkpoints (0 = first contact).
        n_points: ``(K,)`` data points in the model.
        uncertainty: ``(K,)`` uncertainty measure (eq. 8).
        hausdorff: ``(K,)`` Hausdorff distance to the true surface (m).
        chamfer: ``(K,)`` Chamfer distance to the true surface (m).
        state: the final GPIS state.
        path: ``(T, 3)`` probe positions where samples were taken (approach and contacts).
        in_contact: ``(T,)`` bool, True where the sample was a contact (``c = 0``).
        touches: ``(P, 3)`` touch points of the probing baselines (empty when sliding).
        mesh: the final metric mesh (or None).
        seconds: wall time.
        message: a human-readable note (e.g. why there was no contact).
        normal_error: ``(K,)`` mean angle (degrees) between the GP normal and the true normal
            at the true-surface samples (:func:`jaxgpis.metrics.normal_error`).
    """

    strategy: str
    status: str
    travel: np.ndarray
    n_points: np.ndarray
    uncertainty: np.ndarray
    hausdorff: np.ndarray
    chamfer: np.ndarray
    state: GPISState
    path: np.ndarray
    in_contact: np.ndarray
    touches: np.ndarray
    mesh: Any
    seconds: float
    message: str = ""
    normal_error: np.ndarray | None = None

    def at(self, travel: float, field: str = "uncertainty") -> float:
        """``field`` at a travel length, linearly interpolated between checkpoints.

        NaN outside the recorded range (before the first contact or past the end of the run).
        Touch probes record only after each touch, so their checkpoints are irregular.
        """
        t = np.asarray(self.travel)
        if len(t) == 0 or travel < t[0] - 1e-9 or travel > t[-1] + 1e-9:
            return math.nan
        return float(np.interp(travel, t, np.asarray(getattr(self, field), float)))

    def history(self) -> metrics.History:
        return metrics.History(self.travel, self.n_points, self.uncertainty, self.hausdorff)
