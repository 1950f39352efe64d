"""The one place where surfelcore's defaults live.

Every public function takes its defaults from these frozen dataclasses; the C++ core receives
explicit values and has no defaults of its own. ``surfelcore config`` prints them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from functools import partial


@dataclass(frozen=True)
class SurfelConfig:
    """Defaults of :func:`surfelcore.make_surfels` (LiDAR scale, metres)."""

    voxel_size: float = 0.3
    """Edge of the downsampling voxel grid (m)."""
    k: int = 16
    """Neighbours per surfel for the PCA normal (the surfel itself included)."""
    min_range: float = 1.0
    """Depths below this clamp the inverse depth: rho_hat <= 1 / min_range (m)."""
    max_range: float = 120.0
    """Depths above this clamp the inverse depth: rho_hat >= 1 / max_range (m)."""
    radius_mode: str = "perspective"
    """"perspective" (the paper's equations 1-3) or "density" (local point spacing)."""
    density_scale: float = 4.0
    """Density mode: eps = min(1, mean neighbour spacing / (density_scale * voxel_size))."""
    ring_cameras: int = 4
    """Default virtual cameras for a 360-degree LiDAR: a horizontal ring of this many."""
    ring_fov_deg: float = 120.0
    """Full cone opening angle of each ring camera (degrees)."""
    seed: int = 0
    """Seed of the farthest-point sampling start point."""

    def __post_init__(self) -> None:
        # A config is user input, checked when it is built with the bounds make_surfels (and
        # ring_cameras, for the ring) applies to the keywords of the same names; the errors
        # name the field. Imported here, as in RefineConfig: surfelcore.surfels imports this
        # module (its defaults).
        from .surfels._validation import (
            MAX_RING_CAMERAS,
            MIN_FOV_DEG,
            choice,
            integer,
            number_in,
            positive_float,
        )
        from .surfels._validation import seed as checked_seed

        _check_scan_fields(self)
        where = "SurfelConfig"
        put = partial(object.__setattr__, self)
        put("radius_mode", choice(self.radius_mode, f"{where}.radius_mode", RADIUS_MODES))
        put("density_scale", positive_float(self.density_scale, f"{where}.density_scale"))
        put(
            "ring_cameras",
            integer(self.ring_cameras, f"{where}.ring_cameras", 1, MAX_RING_CAMERAS),
        )
        fov = number_in(
            self.ring_fov_deg, f"{where}.ring_fov_deg", MIN_FOV_DEG, 180.0, high_included=False
        )
        put("ring_fov_deg", fov)
        put("seed", checked_seed(self.seed, f"{where}.seed"))


@dataclass(frozen=True)
class DepthConfig:
    """Defaults of :func:`surfelcore.make_surfels_from_depth` (indoor RGB-D scale, metres)."""

    voxel_size: float = 0.03
    k: int = 16
    min_range: float = 0.2
    max_range: float = 10.0

    def __post_init__(self) -> None:
        # Checked when built, as SurfelConfig: make_surfels_from_depth passes these to
        # make_surfels, whose bounds they get.
        _check_scan_fields(self)


RADIUS_MODES = ("perspective", "density")
"""Values of :attr:`SurfelConfig.radius_mode` (``make_surfels``' ``radius_mode``)."""


def _check_scan_fields(config: SurfelConfig | DepthConfig) -> None:
    """The fields ``SurfelConfig`` and ``DepthConfig`` share, checked with make_surfels'
    bounds and stored as plain numbers; errors name ``Class.field``."""
    from .surfels._validation import integer, positive_float  # see SurfelConfig

    where = type(config).__name__
    put = partial(object.__setattr__, config)
    put("voxel_size", positive_float(config.voxel_size, f"{where}.voxel_size"))
    put("k", integer(config.k, f"{where}.k", 3))
    low = positive_float(config.min_range, f"{where}.min_range")
    high = positive_float(config.max_range, f"{where}.max_range")
    if low >= high:
        raise ValueError(f"{where}.min_range ({low}) must be below max_range ({high})")
    put("min_range", low)
    put("max_range", high)


@dataclass(frozen=True)
class RefineConfig:
    """Defaults of :func:`surfelcore.refine_pose` (LiDAR scale, metres, 0.3 m surfels)."""

    max_correspondence_distance: float = 1.0
    """Source surfels whose nearest target surfel is farther than this have no pair (m)."""
    max_iterations: int = 30
    """Gauss-Newton updates at most."""
    residual: str = "plane_to_plane"
    """"point_to_plane", "symmetric" or "plane_to_plane" (GICP with surfel covariances)."""
    kernel: str = "huber"
    """Robust kernel on the residual: "geman_mcclure", "huber" or "none"."""
    kernel_scale: float = 0.1
    """Final robust-kernel scale (m)."""
    kernel_anneal: float = 0.5
    """The scale starts at kernel_scale_initial and shrinks by this factor per update."""
    kernel_scale_initial: float | None = None
    """Kernel scale of the first update (m), between kernel_scale and
    max_correspondence_distance; None: max_correspondence_distance (a start that may be far
    off). A start that is already aligned (a converged coarser pass) can begin lower and skip
    the updates the annealing would spend getting back down."""
    max_normal_angle_deg: float = 60.0
    """Pairs whose normals differ by more than this (either orientation) are dropped (degrees)."""
    plane_epsilon: float = 1e-3
    """plane_to_plane: surfel variance along the normal relative to across it, [1e-12, 1]."""
    inlier_distance: float = 0.3
    """fitness and rmse count source surfels with a target surfel within this (m)."""
    rotation_epsilon_deg: float = 0.01
    """Converged when an update rotates less than this (degrees) ..."""
    translation_epsilon: float = 1e-4
    """... and translates less than this (m)."""
    min_correspondences: int = 30
    """Fewer weighted pairs than this: stop with converged=False (the pose is kept)."""

    def __post_init__(self) -> None:
        # A config is user input, checked when it is built (the errors name the field);
        # refine_pose applies its keywords with dataclasses.replace, so the same checks name
        # them too. Values are stored as plain floats and ints.
        # Imported here: surfelcore.surfels imports this module (its defaults), so the
        # validators can only be reached once the package is importing, as it is by now.
        from .surfels._validation import (
            INT_MAX,
            angle_deg,
            choice,
            integer,
            number_in,
            positive_float,
        )

        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        max_d = positive_float(self.max_correspondence_distance, "max_correspondence_distance")
        put("max_correspondence_distance", max_d)
        put("max_iterations", integer(self.max_iterations, "max_iterations", 0, INT_MAX))
        put("residual", choice(self.residual, "residual", REFINE_RESIDUALS))
        put("kernel", choice(self.kernel, "kernel", REFINE_KERNELS))
        scale = positive_float(self.kernel_scale, "kernel_scale")
        if scale > max_d:
            raise ValueError(
                f"kernel_scale ({scale}) must not exceed max_correspondence_distance ({max_d})"
            )
        put("kernel_scale", scale)
        if self.kernel_scale_initial is not None:
            start = positive_float(self.kernel_scale_initial, "kernel_scale_initial")
            if not scale <= start <= max_d:
                raise ValueError(
                    f"kernel_scale_initial ({self.kernel_scale_initial}) must lie between "
                    f"kernel_scale ({scale}) and max_correspondence_distance ({max_d})"
                )
            put("kernel_scale_initial", start)
        anneal = positive_float(self.kernel_anneal, "kernel_anneal")
        if anneal > 1.0:
            raise ValueError(f"kernel_anneal must lie in (0, 1], got {self.kernel_anneal}")
        put("kernel_anneal", anneal)
        put(
            "max_normal_angle_deg",
            angle_deg(self.max_normal_angle_deg, "max_normal_angle_deg", 90.0),
        )
        # Down to 1e-12 (the core's bound): far smaller ratios overflowed the surfel
        # covariance's inverse and left the pose where it started, reported converged.
        put("plane_epsilon", number_in(self.plane_epsilon, "plane_epsilon", 1e-12, 1.0))
        put("inlier_distance", positive_float(self.inlier_distance, "inlier_distance"))
        put(
            "rotation_epsilon_deg",
            angle_deg(self.rotation_epsilon_deg, "rotation_epsilon_deg", 180.0),
        )
        put("translation_epsilon", number_in(self.translation_epsilon, "translation_epsilon", 0.0))
        put(
            "min_correspondences",
            integer(self.min_correspondences, "min_correspondences", 6, INT_MAX),
        )


REFINE_RESIDUALS = ("point_to_plane", "symmetric", "plane_to_plane")
"""Values of :attr:`RefineConfig.residual`."""
REFINE_KERNELS = ("none", "huber", "geman_mcclure")
"""Values of :attr:`RefineConfig.kernel`."""
SEARCH_MODES = ("auto", "never", "fallback", "always")
"""Values of :attr:`RegisterConfig.search`."""
NETWORK_PRECISIONS = ("auto", "float32", "bfloat16")
"""Values of :attr:`RegisterConfig.network_precision`."""
CAMERA_RINGS = ("scan", "sensor")
"""Values of :attr:`RegisterConfig.cameras`."""
NETWORK_MATCHES = ("level", "upsampled")
"""Values of :attr:`RegisterConfig.network_matches`."""
NETWORK_RESIDUALS = ("point_to_plane", "symmetric")
"""Values of :attr:`RegisterConfig.network_residual`, the residuals of the correspondence
head's Gauss-Newton rounds (``nn.CorrespondenceHead.refine``)."""
NETWORK_WINDOWS = ("level", "inputs")
"""Values of :attr:`RegisterConfig.network_window`, the inlier windows of the correspondence
head's upsampled rounds (``nn.CorrespondenceHead.forward``)."""
_CHOICES = {
    "search": SEARCH_MODES,
    "network_precision": NETWORK_PRECISIONS,
    "cameras": CAMERA_RINGS,
    "network_matches": NETWORK_MATCHES,
    "network_residual": NETWORK_RESIDUALS,
    "network_window": NETWORK_WINDOWS,
}
"""RegisterConfig's string fields and the values each may take."""


@dataclass(frozen=True)
class RegisterConfig:
    """Defaults of :func:`surfelcore.register`."""

    search: str = "auto"
    """How the network's pose becomes the result. "never": refine the network's own pose
    (``refine_pose`` after a first pass with the wide pair gate) and nothing else. "fallback":
    the same, and only when the refined pose scores below ``fallback_fitness`` the rotation
    search around the network's hypotheses runs too (the better of the two is kept; the result
    says whether it ran); when the first pass already scores below it (since 0.6.2), the search
    runs at once and its result is kept: it starts from the network's pose as well, and a wrong
    pose's refinement on every surfel would only cost time. "always": the search runs every
    time (0.1.0's pipeline). "auto": "fallback" for a network that outputs its own pose (the
    correspondence head), "always" for the global heads, whose pose is the nearest group
    element and metres off."""
    fallback_fitness: float = 0.3
    """Score of the refined network pose (its fitness, the share of source surfels with a
    target surfel within 0.3 m, minus ``visibility_weight`` times its free-space contradiction)
    below which "fallback" runs the search (see ``search``; checked after the network pose's
    first pass and again after its refinement on every surfel). Chosen at 0.6.0 with
    ``visibility_weight`` on the 112 simulated val pairs (``benchmarks/choose_visibility.py``):
    the most registered (99), then the fewest searches (29 % of the pairs; 0.25: 98). 0.2.0 to
    0.5.2 used 0.53 on fitness alone (``benchmarks/choose_fallback.py``)."""
    visibility_weight: float = 5.0
    """Refined poses are compared by their fitness minus this times their free-space
    contradiction (``registration.PoseVerifier``: the share of each scan's surfels the pose
    puts where the other scan's sensor saw through): the first pass's ranking and screening,
    the polish, the ``fallback_fitness`` check and the fallback's choice. 0: fitness alone
    (0.5.2's pipeline, bit for bit, with ``fallback_fitness=0.53``). Chosen at 0.6.0 on the 112
    simulated val pairs (``benchmarks/choose_visibility.py``): 0 registered 94, 1 97, 2-3 98, 5
    and 10 99 (at ``fallback_fitness`` 0.53, none lost against 0 from 5 up). Of the 18 val pairs
    fitness alone missed, 13 end on a wrong pose that fits better than the refined true one:
    a corridor or street shifted along itself or turned by 180 degrees, its sensors together."""
    visibility_bin_deg: float = 1.0
    """Azimuth and elevation step (degrees) of the direction bins from each sensor whose nearest
    surfel bounds the space it saw through (at least 0.25). With ``visibility_margin`` checked
    at 0.6.0 on the val pairs (``benchmarks/val_register_grid.py``): 1 or 2 degrees with 0.3 or
    0.5 m registered 99 of 112 (1 degree and 0.5 m searched least), 0.5 degrees or 1 m 98."""
    visibility_margin: float = 0.5
    """A surfel contradicts the other scan's view only when it lies this much (m) ..."""
    visibility_margin_ratio: float = 0.02
    """... plus this share of the bin's nearest range nearer than that nearest surfel (a bin
    spans surfaces at several ranges, more of them far away)."""
    cameras: str = "scan"
    """Virtual cameras of the radii of raw-point inputs. "scan" (since 0.7.0): the default ring
    turned onto each scan's own spin axis when its points are not in their sensor frame
    (``make_surfels(cameras="scan")``), so that the network's input weights do not depend on
    the frame a scan comes in: rotated by 90 degrees about a horizontal axis, a KITTI scan lost
    a third of its surfels' weight to the sensor-frame ring. "sensor": ``make_surfels``'
    default ring in every frame (0.6.8's pipeline, bit for bit). A scan in its sensor frame gets
    the same radii either way. Chosen at 0.7.0 on the simulated val split with each source
    rotated before its surfels were made (``benchmarks/val_rotated_inputs.py``)."""
    network_precision: str = "auto"
    """Dtype of the network's anchor-convolution products ("float32", "bfloat16", or "auto":
    bfloat16 where the CPU multiplies it on AMX tiles, ``surfelcore.nn.native_bfloat16()``,
    float32 elsewhere, where bfloat16 products are slower). On this project's 2-core AMX VM
    bfloat16 took the encoder of a pair from ~150 to ~100 ms; on the 112 simulated val pairs
    it registered 91 where float32 registered 92 (one pair flipped; v2 weights). The pose
    still does not depend on ``num_threads``; it does depend on which of the two ran."""
    top_k: int = 3
    """Rotation hypotheses of the network to refine."""
    network_samples: int = 1
    """Farthest-point samples of each cloud the network matches, each from another start
    (``farthest_point_sampling(seed=SurfelConfig.seed + i)``). With 2 or more, the network's
    own pose is its rounds (``CorrespondenceHead.refine``) on the matches of every sample,
    started from the first sample's pose; the search's hypotheses stay the first sample's. One
    encoder pass per sample: 2 adds ~90 ms per call on a 2-core VM. On the two simulated val
    protocols of the weights' selection (``select_weights.py --mixed-extra 64`` and
    ``val_rotated_inputs.py --cameras scan``, each with ``--set network_samples=2``), 2 lets the
    network alone register 94 and 94 of 112 pairs where 1 registers 93 and 89, but ``register``
    99 and 100 where 1 registers 99 and 101 (one street pair ends on the 180-degree flip): an
    option, not the default. At most 8."""
    network_matches: str = "upsampled"
    """The matches the network's own pose is last refined on (correspondence head; the global
    head has none). "level": its matching level's, 512 surfels of each cloud (0.7.4's pose).
    "upsampled" (since 0.7.5): then the head's rounds again, from that pose, on those matches
    and on the matches of the network's 1,024 input surfels, each given its level's context
    descriptors interpolated to it (``CorrespondenceHead.upsampled_matches``: no second
    encoder pass, ~20 ms per call on a 2-core VM). Two scans' samples of one surface lie up to
    a spacing apart, which biases the rounds' fixed point; the input has twice the surfels of
    the same surfaces. Chosen on simulated val: on 128 val pairs no setting had been chosen on
    (``benchmarks/val_fresh_pairs.py``) the network alone registers 108 where "level"
    registers 106, ``register`` 115 either way; on the two protocols of the weights' selection
    the network alone 95 and 90 of 112 where "level" registers 93 and 89, ``register`` 98 and
    100 where "level" registers 99 and 101 (two pairs whose network pose is wrong either way:
    docs/results.md, 0.7.5). The hypotheses stay the matching level's."""
    network_residual: str = "symmetric"
    """The residual of the point-to-plane rounds of the network's own pose (correspondence
    head, ``CorrespondenceHead.refine``; the global head has none). "point_to_plane": the
    distance along the target normal, what the weights were trained with (0.7.5's pose, bit
    for bit, with ``network_window="level"``). "symmetric" (since 0.7.6): along the bisector
    of the moved source normal and the target normal, so that the two scans' normal errors
    average out instead of the target's alone biasing the fit; the same cost. Chosen on 128
    simulated val pairs no setting had been chosen on (``benchmarks/val_fresh_pairs.py
    --fresh-set 2``, the level's window): the network alone 110 where "point_to_plane"
    registers 109, ``register`` 118 either way (docs/results.md, 0.7.6)."""
    network_window: str = "inputs"
    """The inlier window tau of the network's upsampled rounds (``network_matches="upsampled"``;
    the Procrustes windows shrink from 2 tau to tau / 2, the point-to-plane rounds use tau / 2).
    "level": the matching level's, ``corr_inlier_ratio`` times its surfels' median spacing, as
    every earlier round (0.7.5's pose, bit for bit, with ``network_residual="point_to_plane"``).
    "inputs" (since 0.7.6): the same ratio times the input surfels' own spacing, about 1 / sqrt 2
    of the level's, since those rounds match surfels twice as dense. Chosen on a third set of 128
    simulated val pairs no setting had been chosen on (``benchmarks/val_fresh_pairs.py
    --fresh-set 3``): the network alone 109 where "level" registers 108, ``register`` 121 either
    way (docs/results.md, 0.7.6)."""
    coarse_surfels: int = 2000
    """Every start is first refined with about this many source surfels (an even stride through
    them) and at most ``coarse_iterations`` updates; only the best start is then refined with
    all of them (``refine_pose``'s defaults). 0: every start with all surfels. 1,000 halves the
    pass but lost one of the 96 perturbed real pairs of six seeds that 2,000 registers."""
    final_surfels: int = 6000
    """The last refinement, the kept pose's, uses this many source surfels (evenly through
    their voxel-key order, so spread over the whole scan); 0: every surfel (0.7.1's pipeline).
    Chosen at 0.7.2 on the 112 simulated val pairs (``benchmarks/val_register_grid.py --grid
    final_surfels=0,12000,8000,6000,4000``) as the fewest that register every pair every
    surfel registers (100 each) with the median RE within 0.01 degrees and TE within 0.1 cm of
    every surfel's (0.019 degrees / 0.42 cm; 6,000: 0.020 / 0.45, poses within 0.035 degrees /
    2.0 cm; 4,000: 0.029 / 0.62); the median call 247 -> 229 ms. A KITTI scan has ~30,000."""
    coarse_iterations: int = 15
    """Gauss-Newton updates per start in that first pass (good starts converge in 5-8)."""
    coarse_screen_iterations: int = 5
    """After this many of them only the ``coarse_keep`` fittest starts go on (0: all go on)."""
    coarse_keep: int = 4
    """Starts that go on after screening. On the perturbed real pairs (KITTI and HDL-32, six
    seeds: 96/96 with and without it) screening took a third off the first pass."""
    coarse_max_correspondence_distance: float = 3.0
    """Pair gate of the first pass (m), also when every start uses all surfels; its robust
    kernel anneals from here to ``refine_pose``'s final scale. Wider than refine_pose's 1 m so
    that starts 10-15 degrees off (metres off at 20 m range) still find their pairs: on the 16
    perturbed real pairs of Table 3, 3 m gave 13 successes against 10 for 1 m (seed 0) and 11
    against 11 (seed 1), measured at commit 5aeb472 (2026-12-12) with its narrower rotation
    search."""
    final_kernel_scale_initial: float = 0.1
    """Robust-kernel scale (m) the last refinement, the kept pose on every source surfel, starts
    at (``refine_pose``'s ``kernel_scale_initial``; from its ``kernel_scale`` to its
    ``max_correspondence_distance``). That pose has already been refined on the first pass's
    stride, its kernel annealed from ``coarse_max_correspondence_distance`` down, so the last
    refinement starts at the final scale (0.1). Chosen at 0.6.3 on the 112 simulated val pairs
    (``benchmarks/val_register_grid.py``): 1 (0.6.2: annealed from the 1 m gate again), 0.5,
    0.25 and 0.1 all registered the same 100 with the same median RE / TE (0.019 degrees /
    0.42 cm), the poses within 0.025 degrees / 2.3 mm of 1's; the median call 225, 220, 219,
    210 ms (two or three updates of every surfel fewer)."""
    search_hypotheses: int = 10
    """Rotation search around this many best hypotheses (0: none). The network ranks the 60
    group rotations well but not perfectly (the one nearest the truth is among its best 10 on
    the perturbed real pairs, not always first), and its residual inside the group cell is
    small: its best rotation is often 20-35 degrees off, outside the refinement's basin. When
    its hypotheses hold fewer distinct ones (a correspondence head's repeat a few poses), the
    rest are the group rotations its correspondences voted for most, best first (since 0.6.1:
    val 99 -> 100 of 112, +1 / -0; 20 also 100, 30 99, 60 97, as more regions thin out the
    prefilter's picks)."""
    search_hypothesis_separation_deg: float = 37.5
    """The searched hypotheses are the network's best ones at least this far apart (degrees;
    greedy, best score first): a correspondence head's best-verified hypotheses are mostly
    near-copies of its pose, and a ball of ``search_radius_deg`` around each already covers
    its neighbours. The global heads' hypotheses are group rotations, 72 degrees apart or more,
    so it leaves them as they are."""
    search_radius_deg: float = 37.5
    """Rotations within this angle of each searched hypothesis (about the icosahedral group's
    covering radius, so the ball holds the truth when the hypothesis is its nearest group
    element) ..."""
    search_step_deg: float = 15.0
    """... on a grid of this step (56 rotations per hypothesis at these defaults: the radius
    is not a whole number of steps, so each axis holds +-7.5 and +-22.5 degrees and the identity
    replaces the grid point nearest it; see ``registration.local_rotations``) ..."""
    search_prefilter: int = 0
    """... are ranked by occupancy overlap: all of them (0, the default since 0.7.10), or with
    N > 0 only the N best by how well the scans' normals agree under them (translation-free
    and cheap: ``registration.normal_agreement``), at least half a step apart. The prefilter
    (N = 48 from 0.1.0 to 0.7.9) drops the right rotation where normals are noisy: on
    simulated val HDL-64E park pairs 14-18 m apart (``benchmarks/val_far_scenes.py --scenes
    park``, sets ``--first 0`` and ``--first 48``) 48, 96, 192 and 0 register 33, 35, 36 and 38
    of 48 (the most registered, then the cheapest: 0). Checked on val sets it was not chosen
    on: the 112 pairs of ``val_register_grid.py`` 100 and 100 (+0 / -0), fresh set 4
    (``val_fresh_pairs.py --fresh-set 4``) 114 and 116 of 128 (+2 / -0),
    ``val_rotated_inputs.py --cameras scan`` 100 and 101 of 112 (+1 / -0), park set 4
    (``--first 72``) 16 and 20 of 24 (+4). The cost falls on the searched calls (about 30 %
    of val's): their mean went from 353 to 722 ms on the 2-core VM, the median call from 185
    to 190 ms. It is worse for a search with poor hypotheses: an untrained network's 86 -> 84
    and the search around all 60 cells 83 -> 71 of those 112
    (``benchmarks/val_ablation_search.py``) ..."""
    search_starts: int = 6
    """... and this many of those become extra starts (with their correlation translation)."""
    correlation_cell: float = 2.0
    """Cell (m) of the occupancy correlation that gives the starts their translation and ranks
    the searched rotations; the first pass's wide pair gate absorbs its error."""
    correlation_extent: float = 48.0
    """Surfels within this horizontal distance (m) of each scan's origin enter the correlation."""
    correlation_max_shift: float = 32.0
    """Horizontal translations (m, per axis) the correlation searches."""
    correlation_plane_angle_deg: float | None = 30.0
    """Surfels within this angle of the target's dominant normal (the ground) are left out of
    the correlation; None keeps them (see ``registration.correlation_peaks``)."""
    correlation_height: float = 8.0
    """Surfels within this vertical distance (m) of each scan's origin enter the correlation."""
    correlation_max_vertical_shift: float = 8.0
    """Vertical translations (m, up and down) the correlation searches."""
    correlation_chunk: int = 16
    """Rotations per FFT batch of the correlation (memory against call overhead; the result does
    not depend on it). Times the grid's cells at most 2^26."""
    search_min_separation_deg: float = 7.5
    """Rotations the normal-agreement prefilter keeps are at least this far apart (degrees; half
    of ``search_step_deg``), so that the overlap ranking sees distinct candidates."""
    agreement_z_bins: int = 16
    """Normal agreement: the equal-area sphere grid has this many bands in z ..."""
    agreement_azimuth_bins: int = 32
    """... times this many in azimuth (16 x 32 = 512 cells of ~9 degrees)."""
    agreement_kappa: float = 20.0
    """Concentration of the von Mises-Fisher smoothing of the target's normal histogram
    (20: ~13 degrees; at most 1e6)."""
    local_frame_distance: float = 1000.0
    """When either scan's centre (the coordinate-wise median of its points, which a few stray
    returns do not move) lies farther than this (m) from the origin of the caller's frame
    (georeferenced clouds, UTM), the origin cannot be the sensor, and float32 surfels there lose
    centimetres: register then works in a local frame centred on the target's centre (both
    scans shifted by it, in float64, before surfel extraction) and returns the pose in the
    caller's frame. Nearer, the frame is used as given (the sensor at its origin)."""
    agreement_power: float = 0.25
    """Cell masses of the normal histograms are raised to this power: the ground holds most of a
    LiDAR scan's normals and pins only two of the three angles; at full weight a degree of tilt
    outweighs the walls that fix the heading (at most 16)."""

    def __post_init__(self) -> None:
        # A config is user input: refuse what would fail deep inside (a zero step, a NaN) or
        # allocate without bound (a 1 mm correlation cell, a 1-degree search grid). Values are
        # checked, not stored converted (the fields keep what the caller gave), but for the
        # integers, stored as plain ints: a NumPy uint64 count went on into index arithmetic as
        # float64 (Surfels.select and NumPy refused it deep inside register), and the products
        # below of int8 / int16 / int32 fields raised OverflowError or wrapped past their caps.
        from .surfels._validation import choice, integer, number_in

        for f in fields(self):
            value, where = getattr(self, f.name), f"RegisterConfig.{f.name}"
            if f.name == "correlation_plane_angle_deg" and value is None:
                continue
            if f.name in _CHOICES:
                choice(value, where, _CHOICES[f.name])
            elif f.type in ("int", int):
                low = 1 if f.name in _POSITIVE_INTS else 0
                object.__setattr__(self, f.name, integer(value, where, low, 1_000_000))
            else:
                number_in(value, where, 0.0, low_included=f.name in _NON_NEGATIVE_FLOATS)
        for name in ("search_hypothesis_separation_deg", "search_min_separation_deg"):
            # Two rotations are at most 180 degrees apart, and the suppression compares their
            # cosines: beyond 180 the angle wrapped (360 kept every near-copy, as 0 would).
            where = f"RegisterConfig.{name}"
            number_in(getattr(self, name), where, 0.0, 180.0, low_included=False)
        if self.top_k > 60 or self.search_hypotheses > 60:
            raise ValueError("RegisterConfig.top_k and search_hypotheses are at most 60")
        if self.network_samples > 8:  # each is an encoder pass of both clouds
            raise ValueError(
                f"RegisterConfig.network_samples is at most 8, got {self.network_samples}"
            )
        if self.visibility_margin_ratio >= 1:
            raise ValueError(
                f"RegisterConfig.visibility_margin_ratio must be below 1, got "
                f"{self.visibility_margin_ratio}"
            )
        if self.visibility_bin_deg < MIN_VISIBILITY_BIN_DEG:
            raise ValueError(
                f"RegisterConfig.visibility_bin_deg must be at least {MIN_VISIBILITY_BIN_DEG:g}, "
                f"got {self.visibility_bin_deg}"
            )
        # The last refinement runs with refine_pose's defaults, whose kernel range this is; the
        # first pass anneals from its own gate down to the same final kernel scale.
        low, high = REFINE_DEFAULTS.kernel_scale, REFINE_DEFAULTS.max_correspondence_distance
        if float(self.coarse_max_correspondence_distance) < low:
            raise ValueError(
                f"RegisterConfig.coarse_max_correspondence_distance must be at least "
                f"refine_pose's kernel_scale ({low}), got {self.coarse_max_correspondence_distance}"
            )
        if not low <= float(self.final_kernel_scale_initial) <= high:
            raise ValueError(
                f"RegisterConfig.final_kernel_scale_initial must lie between refine_pose's "
                f"kernel_scale ({low}) and max_correspondence_distance ({high}), got "
                f"{self.final_kernel_scale_initial}"
            )
        if self.coarse_keep < 1:
            raise ValueError("RegisterConfig.coarse_keep must be at least 1, got 0")
        angle = self.correlation_plane_angle_deg
        if angle is not None and angle >= 90:
            raise ValueError(
                f"RegisterConfig.correlation_plane_angle_deg must be below 90, got {angle}"
            )
        # Sizes clamped before rounding (a ratio of 1e308 overflows to inf), so that 1e308 m is
        # refused like 1e4 m instead of raising OverflowError; in Python floats, as a float16
        # cell of 1e-4 m overflowed in its own dtype (an unnamed OverflowError).
        cells = math.prod(
            math.ceil(_clamped((2.0 * float(half) + float(window)) / float(self.correlation_cell)))
            for half, window in (
                (self.correlation_extent, self.correlation_max_shift),
                (self.correlation_extent, self.correlation_max_shift),
                (self.correlation_height, self.correlation_max_vertical_shift),
            )
        )
        if cells > _MAX_CORRELATION_CELLS:
            raise ValueError(
                f"RegisterConfig: the correlation grid would have {cells:.4g} cells (at most "
                f"{_MAX_CORRELATION_CELLS}); raise correlation_cell or lower the extents"
            )
        if cells * self.correlation_chunk > _MAX_CORRELATION_BATCH:
            # One FFT batch holds correlation_chunk grids at once: each size alone within its
            # cap, the two together asked for 9 GB in one allocation.
            raise ValueError(
                f"RegisterConfig: correlation_chunk ({self.correlation_chunk}) grids of "
                f"{cells:.4g} cells would be {cells * self.correlation_chunk:.4g} cells in one "
                f"batch (at most {_MAX_CORRELATION_BATCH}); lower correlation_chunk or raise "
                "correlation_cell"
            )
        search_grid_size(
            self.search_radius_deg,
            self.search_step_deg,
            "RegisterConfig: search_radius_deg / search_step_deg",
            "RegisterConfig.search_radius_deg",
            "RegisterConfig.search_step_deg",
        )
        if float(self.agreement_power) > _MAX_AGREEMENT_POWER:
            raise ValueError(
                f"RegisterConfig.agreement_power must be at most {_MAX_AGREEMENT_POWER:g}, got "
                f"{self.agreement_power}"
            )
        if float(self.agreement_kappa) > _MAX_AGREEMENT_KAPPA:
            raise ValueError(
                f"RegisterConfig.agreement_kappa must be at most {_MAX_AGREEMENT_KAPPA:g}, got "
                f"{self.agreement_kappa}"
            )
        if self.agreement_z_bins * self.agreement_azimuth_bins > _MAX_AGREEMENT_CELLS:
            # The smoothing of the target's normal histogram is a cells x cells float64 matrix.
            raise ValueError(
                f"RegisterConfig: agreement_z_bins * agreement_azimuth_bins must be at most "
                f"{_MAX_AGREEMENT_CELLS}, got {self.agreement_z_bins * self.agreement_azimuth_bins}"
            )


def search_grid_size(
    radius_deg: float,
    step_deg: float,
    names: str,
    radius_name: str = "radius_deg",
    step_name: str = "step_deg",
) -> int:
    """Rotations of the cubic grid around a hypothesis (``registration.local_rotations``'s
    cube, before its ball cut), or ``ValueError`` naming ``names`` beyond the bound (21^3).
    ``radius_deg`` in [0, 180] and ``step_deg`` in (0, 180] (a negative radius gave a negative
    size, a zero step ZeroDivisionError; RegisterConfig took a step of 1e30 degrees, which
    only its search refused, naming ``step_deg``), checked under ``radius_name`` and
    ``step_name``."""
    from .surfels._validation import number_in  # here: surfelcore.surfels imports this module

    radius_deg = number_in(radius_deg, radius_name, 0.0, 180.0)
    step_deg = number_in(step_deg, step_name, 0.0, 180.0, low_included=False)
    # The axis local_rotations builds: np.arange(-radius, radius + slack, step), whose length
    # is this ceil. (2 floor(radius / step) + 1 undercounted a radius that is not a whole
    # number of steps: 37.5 / 15 builds 6 points an axis, 216 in the cube, not 5 and 125.)
    per_axis = math.ceil(_clamped((2.0 * radius_deg + grid_slack(step_deg)) / step_deg))
    per_ball = per_axis**3
    if per_ball > _MAX_SEARCH_GRID:
        raise ValueError(
            f"{names} gives a grid of {per_ball:.4g} rotations per hypothesis (at most "
            f"{_MAX_SEARCH_GRID})"
        )
    return per_ball


def grid_slack(step_deg: float) -> float:
    """Round-off slack (degrees) of the search grid's end point and ball cut: at most a
    millionth of a step (a fixed 1e-9 degrees outgrew steps below it: (0, 1e-10) gave 645
    rotations outside the ball of 0, (0, 1e-11) 535,339 in 20 s, (0, 1e-12) asked for 7.5 GB)."""
    return min(1e-9, 1e-6 * step_deg)


def _clamped(ratio: float) -> float:
    """``ratio`` (a grid size), at most 1e9: far beyond every cap, and finite to round."""
    return min(ratio, 1e9)


_POSITIVE_INTS = {
    "top_k",
    "network_samples",
    "coarse_iterations",
    "correlation_chunk",
    "agreement_z_bins",
    "agreement_azimuth_bins",
}
_NON_NEGATIVE_FLOATS = {"visibility_weight", "visibility_margin_ratio"}
MIN_VISIBILITY_BIN_DEG = 0.25
"""Finest direction bin (degrees) of the free-space check (``RegisterConfig.visibility_bin_deg``,
``registration.FreeSpace``'s ``bin_deg``): 1440 x 721 bins, 8 MB of float64; 0.01 degrees would
ask for 5 GB."""
_MAX_CORRELATION_CELLS = 1 << 22  # 4 M cells: 16 MB per float32 grid (x chunk of them)
# Grids in one FFT batch: the largest grid at the default chunk of 16 (256 MB of float32 before
# padding and the complex spectra).
_MAX_CORRELATION_BATCH = _MAX_CORRELATION_CELLS * 16
_MAX_SEARCH_GRID = 9261  # 21^3: a step of a tenth of the radius
_MAX_AGREEMENT_CELLS = 4096  # its smoothing matrix: 128 MB of float64 (the default 512: 2 MB)
# A vMF concentration of 1e6 is ~0.06 degrees, far below any allowed bin (~3 degrees at 4,096
# cells); far beyond it (1e300) the rounding of cos = 1 overflows the kernel and the ranking
# turns NaN.
_MAX_AGREEMENT_KAPPA = 1e6
# Cell masses (summed confidences, up to ~1e6) raised to the power: at 1,000 they overflowed
# to inf and the ranking turned NaN. 1 is full weight; 16 is far beyond any use.
_MAX_AGREEMENT_POWER = 16.0


SURFEL_DEFAULTS = SurfelConfig()
DEPTH_DEFAULTS = DepthConfig()
REFINE_DEFAULTS = RefineConfig()
REGISTER_DEFAULTS = RegisterConfig()


def as_dict() -> dict[str, dict[str, object]]:
    """All defaults as nested plain dicts (what ``surfelcore config`` prints)."""
    return {
        "make_surfels": asdict(SURFEL_DEFAULTS),
        "make_surfels_from_depth": asdict(DEPTH_DEFAULTS),
        "refine_pose": asdict(REFINE_DEFAULTS),
        "register": asdict(REGISTER_DEFAULTS),
    }
