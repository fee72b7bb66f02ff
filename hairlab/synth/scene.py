"""The scene of a synthetic capture: its options, the head, the cameras on a circle, the wind."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera, CameraGroup, look_at

HEAD_CENTER = np.array([0.0, 0.0, 1.60])
HEAD_RADIUS = 0.09
NODE_SPACING = 0.01  # metres between simulation nodes; stripe centres fall on nodes
BEND_STIFFNESS = 0.01  # per iteration; PBD stiffness depends on the iteration count


@dataclass(frozen=True)
class SynthOptions:
    """What to synthesise.

    Parameters
    ----------
    frames : int
        Frames to render.
    size : (int, int)
        Image width and height.
    cameras : int
        Cameras on the circle.
    seed : int
        Seed for everything random (scene, wind, noise, clicks).
    strands, stripes : int
        Strand count and dyed stripes per strand.
    spacing : float
        Stripe centre spacing along a strand (metres).
    band_length : float
        Length of one dyed band (metres).
    width : float
        Strand (ribbon) width (metres).
    wind : float
        Wind strength multiplier (1 = gusty breeze, 2 = strong).
    head_motion : float
        Head motion multiplier (0 = still; 1 = a few cm and +-10 degrees of yaw).
    fps : float
    label_cameras : tuple of str or None
        Cameras that get first-frame labels (None = all).
    click_noise : float
        Standard deviation of the simulated user's clicks (pixels).
    noise : float
        Sensor noise standard deviation (8-bit levels).
    supersample : int
        Samples per pixel along each axis when rasterising.
    fisheye : bool
        The rig's lenses follow OpenCV's fisheye model (``cv2.fisheye``) instead of the pinhole one.
    format : {"mp4", "png", "png16"}
        Footage as H.264 videos, or as numbered image sequences (8- or 16-bit PNG:
        ``videos/<cam>/<cam>_%05d.png``, the 16-bit ones from the exposure before 8-bit rounding).
    crf : int
        H.264 constant rate factor (0-51; higher = stronger compression).
    offsets : dict of str to float
        Cameras not in sync: camera -> offset in frames (whole and sub-frame); that camera's frame i
        shows the instant i + offset of the first camera's (the reference's) timeline.
    drop : tuple of (str, int)
        Frames the cameras dropped, ``(camera, frame)`` in that camera's own numbering: missing from
        its video, whose timestamps show the gap (mp4 only).

    Studio-like effects (all off by default; :func:`studio_options` draws a set from the seed):

    shutter : float
        Exposure time as a share of the frame interval (0..1): sub-frame motion blur, centred on
        the frame's instant (the truth's).
    specular : float
        Strength of the light's highlights along the strands, with round shading across them (0..2).
    fibre : float
        Strength of the fibre texture: streaks along the strands (0..1).
    band_jitter : float
        Bands dyed by hand (metres): each band is up to this much shorter than `band_length` and
        shifted along its strand within the straight dyed section, so lengths and spacings vary;
        the truth is each band's real centre.
    body : bool
        A neck and shoulders in clothing under the hair.
    backdrop : float
        Shading and wrinkles of the backdrop (0 = flat white, 1 = a cloth backdrop lit unevenly).
    shadow : float
        Darkness of the subject's shadow on the backdrop (0..1).
    objects : int
        At most this many objects of dye-like colours per view (some views get none).
    """

    frames: int = 60
    size: tuple[int, int] = (1920, 1080)
    cameras: int = 8
    seed: int = 0
    strands: int = 13
    stripes: int = 6
    spacing: float = 0.04
    band_length: float = 0.02
    width: float = 0.012
    wind: float = 1.0
    head_motion: float = 0.0
    fps: float = 29.97
    label_cameras: tuple[str, ...] | None = None
    click_noise: float = 0.7
    noise: float = 2.0
    supersample: int = 4
    crf: int = 16
    fisheye: bool = False
    format: str = "mp4"
    shutter: float = 0.0
    specular: float = 0.0
    fibre: float = 0.0
    band_jitter: float = 0.0
    body: bool = False
    backdrop: float = 0.0
    shadow: float = 0.0
    objects: int = 0
    offsets: dict = field(default_factory=dict)
    drop: tuple = ()

    def __post_init__(self):
        _check_faults(self)
        if self.format not in ("mp4", "png", "png16"):
            raise ValueError(f"format must be mp4, png or png16, got {self.format!r}")
        for name in ("frames", "cameras", "strands", "stripes", "supersample"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        w, h = self.size
        if w < 64 or h < 64 or w % 2 or h % 2:
            raise ValueError(f"size must be even and at least 64x64, got {w}x{h}")
        if self.band_length >= self.spacing:
            raise ValueError("band_length must be shorter than spacing")
        for name, hi in (("shutter", 1.0), ("specular", 2.0), ("fibre", 1.0), ("backdrop", 1.0), ("shadow", 1.0)):
            v = getattr(self, name)
            if not 0 <= v <= hi:
                raise ValueError(f"{name} must be between 0 and {hi:g}, got {v}")
        if not 0 <= self.band_jitter <= self.band_length / 2:
            raise ValueError(f"band_jitter must be between 0 and band_length / 2 ({self.band_length / 2:g} m), "
                             f"got {self.band_jitter}")
        if self.objects < 0:
            raise ValueError(f"objects must be at least 0, got {self.objects}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must be between 0 and 51, got {self.crf}")

    @property
    def studio(self) -> bool:
        """Whether any studio-like effect is on."""
        return bool(self.shutter or self.specular or self.fibre or self.band_jitter or self.body or self.backdrop
                    or self.shadow or self.objects)


#: the studio-like effects of :class:`SynthOptions`
STUDIO_FIELDS = ("shutter", "specular", "fibre", "band_jitter", "body", "backdrop", "shadow", "objects", "crf",
                 "noise")


def studio_options(*, seed: int = 0, strength: float = 1.0, **fields) -> SynthOptions:
    """Options for a studio-like capture: every effect on, each strength drawn from `seed`.

    Parameters
    ----------
    seed : int
        The capture's seed; it also draws the strengths (so captures differ in their effects, not
        only in their scenes).
    strength : float
        Scales every effect (0..1.5; 1 = a typical studio).
    **fields
        Other :class:`SynthOptions` fields; an effect given here overrides the drawn one.

    Returns
    -------
    SynthOptions

    Examples
    --------
    >>> o = studio_options(seed=3, frames=10)
    >>> o.studio and 0 < o.shutter <= 1 and o.crf > 16
    True
    """
    if not 0 <= strength <= 1.5:
        raise ValueError(f"strength must be between 0 and 1.5, got {strength}")
    r = np.random.default_rng([seed, 2023])
    k = strength
    preset = {
        "shutter": min(1.0, k * r.uniform(0.3, 0.65)),
        "specular": min(2.0, k * r.uniform(0.5, 1.1)),
        "fibre": min(1.0, k * r.uniform(0.35, 0.8)),
        "band_jitter": min(0.01, k * r.uniform(0.002, 0.004)),
        "body": k > 0,
        "backdrop": min(1.0, k * r.uniform(0.5, 1.0)),
        "shadow": min(1.0, k * r.uniform(0.25, 0.55)),
        "objects": int(round(k * r.integers(1, 4))),
        "crf": int(round(16 + k * r.uniform(7, 12))),
        "noise": 2.0 + k * r.uniform(0.3, 1.5),
    }
    preset.update(fields)
    if "band_length" in preset:
        preset["band_jitter"] = min(preset["band_jitter"], preset["band_length"] / 2)
    return SynthOptions(seed=seed, **preset)


def _check_faults(o: "SynthOptions") -> None:
    """ValueError naming `offsets` or `drop` for cameras the rig lacks, the reference's offset, frames out of range."""
    names = [f"cam{i}" for i in range(max(o.cameras, 0))]
    offsets = {str(k): float(v) for k, v in dict(o.offsets).items()}
    for cam, v in offsets.items():
        if cam not in names:
            raise ValueError(f"offsets: unknown camera {cam!r} (the rig has {', '.join(names)})")
        if not np.isfinite(v) or abs(v) > 30:
            raise ValueError(f"offsets: {cam} = {v} must be a number of frames within +-30")
    if names and offsets.get(names[0], 0.0) != 0.0:
        raise ValueError(f"offsets: {names[0]} is the reference camera, its offset is 0")
    drop = tuple(sorted({(str(c), int(f)) for c, f in o.drop}))
    for cam, f in drop:
        if cam not in names:
            raise ValueError(f"drop: unknown camera {cam!r} (the rig has {', '.join(names)})")
        if not 0 < f < o.frames:
            raise ValueError(f"drop: {cam} frame {f} must be within 1..{o.frames - 1} (frame 0 holds the labels)")
    if drop and o.format != "mp4":
        raise ValueError("drop: dropped frames need mp4 footage (an image sequence has no timestamps)")
    object.__setattr__(o, "offsets", offsets)  # frozen: normalised in place, once
    object.__setattr__(o, "drop", drop)


@dataclass
class SynthCapture:
    """A simulated capture before it is written to disk."""

    options: SynthOptions
    strand_names: list[str]
    stripe_colors: dict[str, list[str]]
    nodes: np.ndarray  # (F, S, P, 3) simulation nodes
    stripe_nodes: np.ndarray  # (J,) node index of each stripe centre
    band_nodes: np.ndarray  # (J, 2) first and last node of each band
    head: np.ndarray  # (F, 4) head centre x, y, z and yaw (radians)
    cameras: CameraGroup
    appearance: dict = field(default_factory=dict)
    band_span: np.ndarray | None = None  # (S, J, 2) dyed ends of each band, in node units (None: band_nodes)

    @property
    def bands(self) -> np.ndarray:
        """(S, J, 2) first and last point of each dyed band along its strand, in node units (floats)."""
        if self.band_span is not None:
            return self.band_span
        S, J = self.nodes.shape[1], len(self.stripe_nodes)
        return np.broadcast_to(self.band_nodes[None].astype(float), (S, J, 2))

    @property
    def stripe_points(self) -> np.ndarray:
        """(F, S, J, 3) true stripe centres: the middle of each dyed band."""
        if self.band_span is None:
            return self.nodes[:, :, self.stripe_nodes]
        return along_strands(self.nodes, self.band_span.mean(axis=-1))

    def nodes_at(self, time: float) -> np.ndarray:
        """(S, P, 3) simulation nodes at `time`, in frames (a float; whole numbers give ``nodes[time]``).

        Between frames the nodes follow a Catmull-Rom cubic through the neighbouring frames: a
        linear blend of recorded positions, so a dyed band's centre stays the midpoint of its ends.
        Times outside the recorded frames are clamped to the first or last frame.
        """
        return _catmull_rom(self.nodes, time)

    def head_at(self, time: float) -> np.ndarray:
        """(4,) head centre x, y, z and yaw at `time` (frames), as :meth:`nodes_at` interpolates."""
        return _catmull_rom(self.head, time)


def along_strands(nodes: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points at node parameters `u` (S, N) along the strands `nodes` (..., S, P, 3), linearly between nodes.

    Returns (..., S, N, 3).
    """
    P = nodes.shape[-2]
    i = np.clip(np.floor(u).astype(int), 0, P - 2)
    w = (u - i)[..., None]
    s = np.arange(u.shape[0])[:, None]
    return nodes[..., s, i, :] * (1 - w) + nodes[..., s, i + 1, :] * w


def _catmull_rom(samples: np.ndarray, time: float) -> np.ndarray:
    """`samples` (F, ...) at fractional index `time`: a Catmull-Rom cubic, exact at whole indices."""
    F = len(samples)
    t = float(np.clip(time, 0, F - 1))
    i = min(int(np.floor(t)), F - 1)
    u = t - i
    if u == 0.0:
        return samples[i].copy()
    p0, p1, p2, p3 = (samples[min(max(k, 0), F - 1)] for k in (i - 1, i, i + 1, i + 2))
    u2, u3 = u * u, u * u * u
    return 0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u2 + (-p0 + 3 * p1 - 3 * p2 + p3) * u3)


# ---------------------------------------------------------------------------
# scene
# ---------------------------------------------------------------------------
def make_cameras(n: int, size: tuple[int, int], rng: np.random.Generator, *, fisheye: bool = False) -> CameraGroup:
    """`n` cameras on a circle around the head, with realistic intrinsics and distortion (`fisheye`: fisheye
    lenses)."""
    w, h = size
    cams = []
    target = HEAD_CENTER + np.array([0.0, 0.0, -0.13])  # the hair hangs below the head centre
    for i in range(n):
        az = 2 * np.pi * i / n + rng.uniform(-0.03, 0.03)
        radius = 1.1 + rng.uniform(-0.05, 0.05)
        eye = np.array([radius * np.cos(az), radius * np.sin(az), HEAD_CENTER[2] - 0.08 + rng.uniform(-0.04, 0.04)])
        rvec, tvec = look_at(eye, target + rng.uniform(-0.02, 0.02, 3))
        f = 2.0 * h * (1 + rng.uniform(-0.03, 0.03))
        K = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-0.01, 0.01) * w],
                      [0, f * (1 + rng.uniform(-0.002, 0.002)), (h - 1) / 2 + rng.uniform(-0.01, 0.01) * h],
                      [0, 0, 1]])
        dist = np.array([rng.uniform(-0.14, -0.05), rng.uniform(0.0, 0.08), rng.uniform(-5e-4, 5e-4),
                         rng.uniform(-5e-4, 5e-4), 0.0])
        if fisheye:  # near-equidistant lenses from their own generator, so the rig and the scene stay the same
            lens = np.random.default_rng([i, 18])
            dist = np.array([lens.uniform(-0.05, 0.05), lens.uniform(-0.02, 0.02), lens.uniform(-0.005, 0.005), 0.0])
        cams.append(Camera(f"cam{i}", (w, h), K, dist, rvec, tvec, model="fisheye" if fisheye else "pinhole"))
    return CameraGroup(cams, {"source": "hairlab.synth (ground truth)"})


def _root_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors (head frame) of the strand roots: around the back and sides of the scalp."""
    az = np.linspace(np.radians(40), np.radians(320), n) + rng.uniform(-0.05, 0.05, n)
    el = np.where(np.arange(n) % 2 == 0, np.radians(22), np.radians(42)) + rng.uniform(-0.05, 0.05, n)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def _head_pose(t: np.ndarray, amount: float) -> tuple[np.ndarray, np.ndarray]:
    """Head centre (T, 3) and yaw (T,) at times `t` (seconds)."""
    offset = amount * np.stack([0.025 * np.sin(2 * np.pi * 0.35 * t),
                                0.03 * np.sin(2 * np.pi * 0.23 * t + 1.0),
                                0.01 * np.sin(2 * np.pi * 0.5 * t)], axis=1)
    yaw = amount * np.radians(10) * np.sin(2 * np.pi * 0.3 * t)
    return HEAD_CENTER + offset, yaw


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _wind(t: float, phases: np.ndarray, strength: float) -> np.ndarray:
    """Gusty wind velocity (S, 3) at time t: a slowly turning mean flow plus per-strand turbulence."""
    gust = 1.1 + 0.7 * np.sin(2 * np.pi * 0.45 * t) + 0.45 * np.sin(2 * np.pi * 1.3 * t + 0.7) \
        + 0.25 * np.sin(2 * np.pi * 2.9 * t + 2.1)
    heading = np.radians(20) + 0.6 * np.sin(2 * np.pi * 0.17 * t)
    base = strength * 1.5 * max(gust, 0.05) * np.array([np.cos(heading), np.sin(heading), 0.05])
    turb = strength * 0.5 * np.stack([np.sin(2 * np.pi * 1.7 * t + phases),
                                      np.cos(2 * np.pi * 1.1 * t + 2 * phases),
                                      0.5 * np.sin(2 * np.pi * 2.3 * t + 3 * phases)], axis=1)
    return base[None] + turb
