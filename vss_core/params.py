"""Frozen parameter objects, validated at construction.

Each has ``to_dict()`` (stored in zarr attributes so every artefact says how it was
made) and ``from_dict()``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

__all__ = ["Params", "IngestParams", "WaveletParams", "PCAParams", "TransitionParams", "GraphParams",
           "IncrementalParams", "PoseParams", "SelectionParams", "TrajectoryParams", "BuildParams", "RenderParams", "check_bounded"]

_CODECS = ("zstd", "blosc-lz4", "none")


class Params:
    """Base of the frozen parameter objects: ``to_dict()`` / ``from_dict()``."""

    def to_dict(self) -> dict:
        """JSON-serialisable dict of the fields (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict):
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown parameter(s) {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def check_bounded(owner: str, limits: dict, obj) -> dict:
    """Validate numeric fields against ``limits`` (``name: (low, high, low inclusive)``).

    Returns
    -------
    dict of str to float
        The fields as floats (for ``object.__setattr__`` in a frozen ``__post_init__``).

    Raises
    ------
    ValueError
        A field that is not a finite number or lies outside its range, named as
        ``owner.name``.
    """
    out = {}
    for name, (lo, hi, incl) in limits.items():
        raw = getattr(obj, name)
        try:
            if isinstance(raw, bool):
                raise TypeError
            val = float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{owner}.{name} is {raw!r}; expected a number") from None
        if not (math.isfinite(val) and (lo <= val if incl else lo < val) and val <= hi):
            raise ValueError(f"{owner}.{name} is {raw!r}; expected "
                             f"{lo} {'<=' if incl else '<'} {name} <= {hi}")
        out[name] = val
    return out


@dataclass(frozen=True)
class IngestParams(Params):
    """How frames are laid out in the corpus store.

    Attributes
    ----------
    frames_per_chunk : int
        Frames per zarr chunk along the frame axis (a chunk spans whole frames).
        16 measured best for both ingest and read throughput
        (``bench/bench_ingest.py --parts chunks``, see README).
    texture_dtype : {"float16", "float32"}
        Stored texture precision.  float16 holds HALF EXR input exactly and halves
        the store; FLOAT input is rounded to the nearest half.
    codec : {"zstd", "blosc-lz4", "none"}
        Compression of frame chunks.  Blosc LZ4 with byte shuffle gave the smallest
        store and reads twice as fast as zstd (the build reads the frames several
        times).
    clevel : int
        Compression level of the codec.
    """

    frames_per_chunk: int = 16
    texture_dtype: str = "float16"
    codec: str = "blosc-lz4"
    clevel: int = 5

    def __post_init__(self):
        if not isinstance(self.frames_per_chunk, int) or self.frames_per_chunk < 1:
            raise ValueError(f"frames_per_chunk is {self.frames_per_chunk!r}; expected an "
                             "integer >= 1")
        if self.texture_dtype not in ("float16", "float32"):
            raise ValueError(f"texture_dtype is {self.texture_dtype!r}; expected 'float16' or "
                             "'float32'")
        if self.codec not in _CODECS:
            raise ValueError(f"codec is {self.codec!r}; expected one of {_CODECS}")
        if not isinstance(self.clevel, int) or not 0 <= self.clevel <= 22:
            raise ValueError(f"clevel is {self.clevel!r}; expected an integer 0..22")


@dataclass(frozen=True)
class WaveletParams(Params):
    """The wavelet decomposition and denoising of every frame.

    Attributes
    ----------
    depth_levels, texture_levels : int or None
        Haar levels (``None``: as many as the size allows without padding; 200x200
        depth allows 3).  Texture defaults to 6 levels (512 -> 8x8 approximation):
        the coarser levels 7..9 hold 1..16 coefficients per channel and add nothing
        a PCA of the 8x8 approximation does not see.
    median_levels : int
        How many of the finest levels get the 3x3x3 median filter (the paper: the
        highest-frequency level only).
    """

    depth_levels: int | None = None
    texture_levels: int | None = 6
    median_levels: int = 1

    def __post_init__(self):
        for name in ("depth_levels", "texture_levels"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 0):
                raise ValueError(f"{name} is {v!r}; expected None or an integer >= 0")
        if not isinstance(self.median_levels, int) or self.median_levels < 0:
            raise ValueError(f"median_levels is {self.median_levels!r}; expected an integer >= 0")


@dataclass(frozen=True)
class PoseParams(Params):
    """Rigid head stabilisation (:mod:`vss_core.similarity.pose`).

    Attributes
    ----------
    enabled : bool
        Estimate every frame's head pose and compute the metric (and play back) on
        frames stabilised to the reference pose.  Off: frames are used as captured.
    reference_frames : int
        Frames sampled evenly over the corpus to make the reference surface and find
        the rigid region.
    rigid_spread : float
        A face pixel is rigid when the aligned sample's depth varies there at most this
        many times as much as at the quietest face pixels (about the sensor noise).
    points : int
        Rigid-region points per frame the fit uses (evenly subsampled).
    iterations : int
        Gauss--Newton steps per frame (at most; most frames converge in a few).
    min_coverage : float
        A frame needs at least this fraction of the rigid points (seen and inside the
        reference) to get a pose of its own.
    max_residual_mm : float
        A frame whose fit leaves a larger robust RMS residual has no pose of its own.
    min_shift_px : float
        A frame whose stabilisation would move no point of the face's bounding box by
        this many depth pixels is used exactly as captured.
    """

    enabled: bool = True
    reference_frames: int = 96
    rigid_spread: float = 2.0
    points: int = 3000
    iterations: int = 12
    min_coverage: float = 0.5
    max_residual_mm: float = 2.0
    min_shift_px: float = 0.05

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"PoseParams.enabled is {self.enabled!r}; expected true or false")
        for name, lo in (("reference_frames", 3), ("points", 12), ("iterations", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"PoseParams.{name} is {v!r}; expected an integer >= {lo}")
        limits = {"rigid_spread": (1.0, 100.0, True), "min_coverage": (0.0, 1.0, True),
                  "max_residual_mm": (0.0, 1000.0, False), "min_shift_px": (0.0, 10.0, True)}
        for name, val in check_bounded("PoseParams", limits, self).items():
            object.__setattr__(self, name, val)


@dataclass(frozen=True)
class PCAParams(Params):
    """Hierarchical streaming PCA and the global choice of the similarity basis.

    Attributes
    ----------
    n_components : int
        Components of the similarity basis chosen across all levels (paper: 10).
    per_level : int
        Components kept per level (and modality) before the global choice.
    oversample : int
        Extra random directions of the randomized SVD.
    power_iterations : int
        Extra covariance products of the randomized subspace iteration (one pass
        over the frames each); 0 already weighs the spectrum by S^2.
    depth_weight, texture_weight : float
        Share of the similarity each modality gets.  Each modality's coefficients are
        scaled so that its total variance equals its weight: geometry (mm) and texture
        (0..1) have no common unit, so by default (1, 1) each contributes half of the
        variance, whatever the units.
    seed : int
        Seed of the random test matrices.
    """

    n_components: int = 10
    per_level: int = 10
    oversample: int = 10
    power_iterations: int = 0
    depth_weight: float = 1.0
    texture_weight: float = 1.0
    seed: int = 0

    def __post_init__(self):
        for name in ("n_components", "per_level"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} is {v!r}; expected an integer >= 1")
        for name in ("oversample", "power_iterations", "seed"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} is {v!r}; expected an integer >= 0")
        for name in ("depth_weight", "texture_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"{name} is {v!r}; expected a finite number >= 0")
        if self.depth_weight + self.texture_weight <= 0:
            raise ValueError("depth_weight + texture_weight must be > 0")


@dataclass(frozen=True)
class TransitionParams(Params):
    """The frame-to-frame transition matrix.

    Attributes
    ----------
    sigma_scale : float
        sigma = sigma_scale x mean pairwise distance (paper: half, 0.5).
    diagonal_taps : tuple of float
        Weights of the diagonal filter over frame offsets -1, 0, +1 (the paper's
        3-frame window; binomial by default).  Taps that would leave a session are
        dropped and the rest renormalised.
    block : int
        Rows and columns per block (and zarr chunk) of the F x F matrix.
    sigma_pairs : int
        Where the corpus has more than 16 times this many ordered pairs of frames
        (F (F - 1); F > 8,000 at 4 M), the mean distance is taken over this many
        seeded uniform pairs instead of every pair (there the sample is the faster:
        :data:`vss_core.similarity.transitions.SAMPLE_ABOVE`); 0: always every pair.
        Its error is measured by ``bench/bench_build.py --parts sigma``.
    """

    sigma_scale: float = 0.5
    diagonal_taps: tuple = (0.25, 0.5, 0.25)
    block: int = 2048
    sigma_pairs: int = 4_000_000

    def __post_init__(self):
        if not self.sigma_scale > 0:
            raise ValueError(f"sigma_scale is {self.sigma_scale!r}; expected > 0")
        taps = tuple(float(t) for t in self.diagonal_taps)
        if len(taps) % 2 != 1 or any(t < 0 for t in taps) or sum(taps) <= 0:
            raise ValueError(f"diagonal_taps is {self.diagonal_taps!r}; expected an odd number "
                             "of non-negative weights")
        object.__setattr__(self, "diagonal_taps", taps)
        if not isinstance(self.block, int) or self.block < 16:
            raise ValueError(f"block is {self.block!r}; expected an integer >= 16")
        if isinstance(self.sigma_pairs, bool) or not isinstance(self.sigma_pairs, int) \
                or self.sigma_pairs < 0:
            raise ValueError(f"sigma_pairs is {self.sigma_pairs!r}; expected an integer >= 0 "
                             "(0: every pair)")


@dataclass(frozen=True)
class GraphParams(Params):
    """The dynamic-phoneme unit graph.

    Attributes
    ----------
    min_prob : float
        Edges whose best stitch has a lower transition probability are pruned
        (playing on, P = 1, is always kept).  With sigma = half the mean distance,
        P = 0.1 is a distance of 1.15 times the mean.
    phonotactic : bool
        Prune edges between classes that never follow each other in English, as
        observed in the CMU dictionary (within words, and any word-final class
        before any word-initial class); silence may precede or follow anything.
    within_class_weight : float
        Factor (0..1] on the probability of an edge between two different units of
        the same class (1: no penalty).  Such joins are needed wherever the target
        has two phones of one class in a row ("this sip", "hot dog"); a unit is never
        joined to itself.
    continuation_frames : int
        Between two units of one session that do not follow each other, a stitch
        ``a -> b`` with ``|b - (a + 1)| <=`` this many frames is not allowed: it would
        play the capture on through the units in between as if it were a join.
    block_units : int
        Units whose rows of the transition matrix are read per task.
    """

    min_prob: float = 0.1
    phonotactic: bool = True
    within_class_weight: float = 1.0
    continuation_frames: int = 2
    block_units: int = 64

    def __post_init__(self):
        if not 0.0 <= self.min_prob < 1.0:
            raise ValueError(f"min_prob is {self.min_prob!r}; expected 0 <= min_prob < 1")
        if not isinstance(self.block_units, int) or self.block_units < 1:
            raise ValueError(f"block_units is {self.block_units!r}; expected an integer >= 1")
        v = self.within_class_weight
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v <= 1.0:
            raise ValueError(f"GraphParams.within_class_weight is {v!r}; expected 0 < w <= 1")
        object.__setattr__(self, "within_class_weight", float(v))
        v = self.continuation_frames
        if isinstance(v, bool) or not isinstance(v, int) or v < -1:
            raise ValueError(f"GraphParams.continuation_frames is {v!r}; expected an integer "
                             ">= -1 (-1: no masking)")


@dataclass(frozen=True)
class TrajectoryParams(Params):
    """The trajectory predictor of the trajectory target cost
    (:mod:`vss_core.graph.trajectory`).

    Attributes
    ----------
    half_window : int
        Frames of phone context on each side of the predicted frame.
    step : int
        Offsets of the window are ``-half_window, -half_window + step, ..``.
    ridge : float
        Ridge penalty (on one-hot inputs: roughly the number of frames of evidence
        below which a coefficient is shrunk to the mean).
    samples : int
        Points per half of a candidate's span at which it is compared.
    phone_terms : bool
        Add inputs in phone time: the current phone's class times its relative position
        (and its square), the neighbours' classes fading in towards them.
    """

    half_window: int = 4
    step: int = 1
    ridge: float = 1.0
    samples: int = 4
    phone_terms: bool = True

    def __post_init__(self):
        for name, lo in (("half_window", 0), ("step", 1), ("samples", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"TrajectoryParams.{name} is {v!r}; expected an integer "
                                 f">= {lo}")
        r = self.ridge
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) \
                or r <= 0:
            raise ValueError(f"TrajectoryParams.ridge is {r!r}; expected a number > 0")
        object.__setattr__(self, "ridge", float(r))
        if not isinstance(self.phone_terms, bool):
            raise ValueError(f"TrajectoryParams.phone_terms is {self.phone_terms!r}; "
                             "expected a bool")


TARGET_COSTS = ("context", "trajectory")


@dataclass(frozen=True)
class SelectionParams(Params):
    """Unit selection's target cost and how the build chooses it.

    Two target costs share the Viterbi search with the join cost ``-ln P``: the
    context cost (:mod:`vss_core.graph.context`) and the trajectory cost
    (:mod:`vss_core.graph.trajectory`).  The build splits the corpus into a tuning
    and a test part (:mod:`vss_core.evaluation.protocol`, every ``test_every``-th
    session is test) and chooses the cost and its weight by resynthesising tuning
    sentences only, each fold's models fitted without the fold
    (:mod:`vss_core.evaluation.tuning`).

    Attributes
    ----------
    context_weight : float or None
        Weight of the context target cost against the join cost.  Given (and
        ``target_cost`` None): the context cost at this weight is used, nothing tuned.
    weights : tuple of float
        The context weights the build tries.
    target_cost : {"context", "trajectory"} or None
        Force one cost (its weight still tuned unless given); None: the build chooses.
    trajectory_weight : float or None
        Weight of the trajectory cost (None: tuned over ``trajectory_weights``).
    trajectory_weights : tuple of float
    tune_sentences : int
        Tuning sentences the choice resynthesises (at most).
    test_every : int
        Every ``test_every``-th session (the 3rd, 6th, ...) is the test part.
    trajectory_half_window, trajectory_step, trajectory_ridge, trajectory_samples, \
    trajectory_phone_terms
        :class:`TrajectoryParams`.
    mouth_depth_share : float
        Share of the mouth region's depth against its texture in the mouth-region
        metric, 0..1 (:func:`vss_core.graph.mouth.mouth_metric`; 0: texture only,
        0.5: the two alike).  On the rig's tuning split 0, 0.1, 0.25 and 0.5 scored
        alike (0.483-0.496 of random), so the neutral 0.5 is the default.
    """

    context_weight: float | None = None
    weights: tuple = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
    target_cost: str | None = None
    trajectory_weight: float | None = None
    trajectory_weights: tuple = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
    tune_sentences: int = 40
    test_every: int = 3
    trajectory_half_window: int = 4
    trajectory_step: int = 1
    trajectory_ridge: float = 1.0
    trajectory_samples: int = 4
    trajectory_phone_terms: bool = True
    mouth_depth_share: float = 0.5

    def __post_init__(self):
        d = self.mouth_depth_share
        if isinstance(d, bool) or not isinstance(d, int | float) or not 0 <= d <= 1:
            raise ValueError(f"SelectionParams.mouth_depth_share is {d!r}; expected a "
                             "number from 0 to 1")
        for name in ("context_weight", "trajectory_weight"):
            w = getattr(self, name)
            if w is not None and (isinstance(w, bool) or not isinstance(w, int | float)
                                  or not math.isfinite(w) or w < 0):
                raise ValueError(f"SelectionParams.{name} is {w!r}; expected None or a "
                                 "number >= 0")
        for name in ("weights", "trajectory_weights"):
            raw = getattr(self, name)
            try:
                ws = tuple(float(x) for x in raw)
            except (TypeError, ValueError):
                ws = ()
            if not ws or any(not math.isfinite(x) or x < 0 for x in ws):
                raise ValueError(f"SelectionParams.{name} is {raw!r}; expected numbers >= 0")
            object.__setattr__(self, name, ws)
        if self.target_cost is not None and self.target_cost not in TARGET_COSTS:
            raise ValueError(f"SelectionParams.target_cost is {self.target_cost!r}; expected "
                             f"None or one of {TARGET_COSTS}")
        v = self.tune_sentences
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            raise ValueError(f"SelectionParams.tune_sentences is {v!r}; expected an integer "
                             ">= 2")
        v = self.test_every
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            raise ValueError(f"SelectionParams.test_every is {v!r}; expected an integer >= 2")
        self.trajectory()  # validates the predictor's fields

    def trajectory(self) -> TrajectoryParams:
        """The trajectory predictor's parameters."""
        return TrajectoryParams(half_window=self.trajectory_half_window,
                                step=self.trajectory_step, ridge=self.trajectory_ridge,
                                samples=self.trajectory_samples,
                                phone_terms=self.trajectory_phone_terms)


@dataclass(frozen=True)
class IncrementalParams(Params):
    """When a build may extend the current version instead of refitting the metric.

    "The metric" is the similarity basis (per-block means and components, the global
    components, the modality scale, the depth fill) together with the transition
    sigma.  An incremental build keeps both and only projects the new sessions'
    frames; a full build (``full=True``, or a drift above the threshold) refits both.

    Attributes
    ----------
    drift_threshold : float
        Refit when the drift exceeds this.  The drift is the fraction of the new
        frames' weighted variance (about the basis's means) that the kept basis
        leaves unexplained, divided by the same fraction for the frames the basis
        was fit on (``1 - explained``): about 1 for frames like the old ones, larger
        for frames the basis describes poorly.  Measured: a new session of the same
        synthetic speaker drifts 1.3 (tests) to 1.6 (2,000-frame rig corpus); a session
        of mostly unseen noise 10 to 28.
    """

    drift_threshold: float = 2.0

    def __post_init__(self):
        v = self.drift_threshold
        if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
            raise ValueError(f"drift_threshold is {v!r}; expected a number > 0")


@dataclass(frozen=True)
class BuildParams:
    """All parameters of ``vss build`` (similarity, transitions, graph, incremental)."""

    pose: PoseParams = field(default_factory=PoseParams)
    wavelet: WaveletParams = field(default_factory=WaveletParams)
    pca: PCAParams = field(default_factory=PCAParams)
    transitions: TransitionParams = field(default_factory=TransitionParams)
    graph: GraphParams = field(default_factory=GraphParams)
    selection: SelectionParams = field(default_factory=SelectionParams)
    incremental: IncrementalParams = field(default_factory=IncrementalParams)

    def to_dict(self) -> dict:
        return {"pose": self.pose.to_dict(), "wavelet": self.wavelet.to_dict(),
                "pca": self.pca.to_dict(),
                "transitions": self.transitions.to_dict(), "graph": self.graph.to_dict(),
                "selection": self.selection.to_dict(), "incremental": self.incremental.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> BuildParams:
        """Inverse of :meth:`to_dict` (missing parts take their defaults)."""
        parts = {"pose": PoseParams, "wavelet": WaveletParams, "pca": PCAParams,
                 "transitions": TransitionParams,
                 "graph": GraphParams, "selection": SelectionParams,
                 "incremental": IncrementalParams}
        unknown = set(d) - set(parts)
        if unknown:
            raise ValueError(f"BuildParams: unknown part(s) {sorted(unknown)}; expected "
                             f"{sorted(parts)}")
        return cls(**{k: parts[k].from_dict(v) for k, v in d.items()})

    def metric_dict(self) -> dict:
        """The parameters that define the metric (pose reference, basis and sigma)."""
        return {"pose": self.pose.to_dict(), "wavelet": self.wavelet.to_dict(),
                "pca": self.pca.to_dict(), "sigma_scale": self.transitions.sigma_scale}

    def with_metric(self, metric_params: dict) -> BuildParams:
        """These parameters with the metric's (pose, wavelet, PCA, sigma scale) replaced."""
        pose = PoseParams.from_dict(metric_params["pose"]) if "pose" in metric_params \
            else PoseParams(enabled=False)  # a metric made before stabilisation existed
        return replace(self, pose=pose,
                       wavelet=WaveletParams.from_dict(metric_params["wavelet"]),
                       pca=PCAParams.from_dict(metric_params["pca"]),
                       transitions=replace(self.transitions,
                                           sigma_scale=metric_params["sigma_scale"]))


@dataclass(frozen=True)
class RenderParams(Params):
    """How a face (depth map + texture) is rendered into video frames.

    Coordinates follow the capture camera: ``x`` to the right, ``y`` down, depth
    (``z``) away from the camera, in mm; the depth map's rows and columns cover
    ``field_mm`` centred on the optical axis.

    Attributes
    ----------
    width, height : int
        Output frame size in pixels: even (yuv420p), 16..4096.  Multiples of 16
        avoid a rescale by the H.264 encoder.
    field_mm : (float, float)
        Field of view (rows, cols) in mm covered by both the depth map and the
        texture (:data:`vss_core.rig.face.FIELD_MM`).
    head_motion_deg : float
        Bound on the added head rotation, degrees per axis
        (:func:`vss_core.render.headmotion.head_motion`), 0..20.
    head_radius_mm : float
        The rotation centre lies this far behind the median face depth, on the
        optical axis.
    light_dir : (float, float, float)
        Direction towards the light: x right, y down, z towards the camera (the
        convention of :func:`vss_core.render.preview.shade_depth`).  Normalised on
        construction; must not be zero.
    ambient, diffuse : float
        Lambert lighting ``albedo * (ambient + diffuse * max(n . l, 0))``, each >= 0.
    background : float
        Grey of the background as displayed (sRGB-encoded), 0..1.
    fov_deg : float
        Vertical field of view of the perspective camera, degrees (1..120).  The
        default 24 frames the 200 mm field at 550 mm with a margin.
    camera_offset_mm : float
        The virtual camera sits this far behind the capture camera, on the optical
        axis (0: the capture camera itself), >= 0.
    mesh_step : int
        Depth pixels between mesh vertices, 1..8.  Shading (normals) and the outline
        of the surface are per depth pixel whatever the step; the mesh only places
        the surface in space.  2 renders about four times faster than 1 on Mesa's
        llvmpipe, whose cost is per triangle.
    normal_smooth_px : float
        Gaussian sigma (depth pixels) of the NaN-aware smoothing of the depth before
        its normals are taken, 0..10 (0: none).  Sensor noise of 0.4 mm on a 1 mm
        grid tilts raw normals by ~15 degrees.
    msaa : int
        Multisample anti-aliasing samples: 0 (off), 2, 4 or 8.  The outline is
        anti-aliased without it; multisampling smooths only occlusion edges inside
        the face and doubles the cost on llvmpipe.
    """

    width: int = 480
    height: int = 480
    field_mm: tuple = (200.0, 200.0)
    head_motion_deg: float = 3.0
    head_radius_mm: float = 90.0
    light_dir: tuple = (-0.35, -0.45, 1.0)
    ambient: float = 0.3
    diffuse: float = 0.8
    background: float = 0.2
    fov_deg: float = 24.0
    camera_offset_mm: float = 0.0
    mesh_step: int = 2
    normal_smooth_px: float = 1.0
    msaa: int = 0

    def __post_init__(self):
        set_ = object.__setattr__
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 4096 or v % 2:
                raise ValueError(f"RenderParams.{name} is {v!r}; expected an even integer "
                                 "16..4096")

        def number(name, v):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"RenderParams.{name} is {v!r}; expected a finite number")
            return float(v)

        def vector(name, n):
            v = getattr(self, name)
            try:
                out = tuple(number(name, x) for x in v)
            except TypeError:
                out = ()
            if len(out) != n:
                raise ValueError(f"RenderParams.{name} is {v!r}; expected {n} numbers")
            return out

        field = vector("field_mm", 2)
        if min(field) <= 0:
            raise ValueError(f"RenderParams.field_mm is {self.field_mm!r}; expected sizes > 0")
        set_(self, "field_mm", field)
        light = vector("light_dir", 3)
        norm = math.sqrt(sum(x * x for x in light))
        if norm == 0:
            raise ValueError("RenderParams.light_dir is (0, 0, 0); expected a direction")
        set_(self, "light_dir", tuple(x / norm for x in light))
        limits = {  # name: (low, high, low inclusive)
            "head_motion_deg": (0.0, 20.0, True),
            "head_radius_mm": (0.0, 1000.0, True),
            "ambient": (0.0, 10.0, True),
            "diffuse": (0.0, 10.0, True),
            "background": (0.0, 1.0, True),
            "fov_deg": (1.0, 120.0, True),
            "camera_offset_mm": (0.0, 1e5, True),
            "normal_smooth_px": (0.0, 10.0, True),
        }
        for name, val in check_bounded("RenderParams", limits, self).items():
            set_(self, name, val)
        v = self.mesh_step
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 8:
            raise ValueError(f"RenderParams.mesh_step is {v!r}; expected an integer 1..8")
        if isinstance(self.msaa, bool) or self.msaa not in (0, 2, 4, 8):
            raise ValueError(f"RenderParams.msaa is {self.msaa!r}; expected 0, 2, 4 or 8")

