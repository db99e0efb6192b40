"""Sensors of the boom: what a real machine measures instead of the full state.

A :class:`SensorSet` is a tuple of sensors (joint encoders, strain gauges near the beam
roots, a platform IMU, cylinder-length transducers), each with its sample rate, seeded
noise, bias and quantization where physical. Its measurement function
``h(x, u, p)`` (:meth:`SensorSet.measurement_function`) is a CasADi function of the
boom model; :meth:`SensorSet.measure` adds the noise of sample ``k`` (drawn from
``numpy.random.default_rng([seed, k])``, so a resumed run draws the same noise), the
bias and the quantization. The simulator reads the sensors of a controller that has
them (``controller.sensors``) on the true plant with the run's parameters, and hands
the readings to the controller as a :class:`Measurement`. Named sets:
:func:`sensor_set` (``"full-state"``, today's behaviour, ``"standard"``,
``"encoders"``, ``"cylinder"``). The derivation of every channel is in
docs/design/output_feedback.md.

A boom of N sections has an encoder per joint (``theta1..thetaN``), a strain gauge per
section (``strain1..strainN``, at 10 % of the section, of the section's ``height`` from
the boom file or the default heights), the IMU on the platform at the tip of the last
section, and a length transducer per cylinder: ``sensor_set(name, boom=spec)`` with a
:class:`~workbench.model.spec.BoomSpec` (or a plant, or the number of joints). The sets
keep their names; the two-beam sets are today's.

>>> s = sensor_set("standard")
>>> s.channels
('theta1', 'theta2', 'strain1', 'strain2', 'accel_x', 'accel_y', 'gyro_z')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .integrators.cache import compiled_functions
from .model.boom import FlexibleBoom
from .params import ConfigurationError

__all__ = [
    "JointEncoders",
    "StrainGauges",
    "PlatformIMU",
    "CylinderTransducers",
    "SensorSet",
    "Measurement",
    "SENSOR_SETS",
    "sensor_set",
    "strain_gain",
    "platform_acceleration",
    "DEFAULT_SECTION_HEIGHTS",
    "default_section_heights",
]

SENSOR_SETS = ("full-state", "standard", "encoders", "cylinder")
"""Named sensor sets (:func:`sensor_set`)."""

DEFAULT_SECTION_HEIGHTS = (0.5, 0.4)
"""Section heights in m of the strain gauges' sections when a boom file gives none: the
first section's, then every other section's (Table 1's two beams: 0.5 m, 0.4 m)."""


def default_section_heights(n_sections: int) -> tuple[float, ...]:
    """:data:`DEFAULT_SECTION_HEIGHTS` for ``n_sections`` (the outer value repeated)."""
    first, rest = DEFAULT_SECTION_HEIGHTS
    return (first,) + (rest,) * (int(n_sections) - 1)


def _count(owner: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigurationError(
            f"{owner}.n_joints must be an integer >= 1, got {value!r}", "n_joints", value
        )
    return int(value)


def _match(owner: str, n: int, plant, what: str) -> None:
    if n != plant.n_joints:
        raise ConfigurationError(
            f"{owner} has {n} {what} but the plant has {plant.n_joints} joints (build the "
            "set for the boom: sensor_set(name, boom=...))",
            "sensors",
            owner,
        )


def _positive(owner: str, name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigurationError(
            f"{owner}.{name} must be finite and > 0, got {value!r}", name, value
        )


def _nonneg(owner: str, name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ConfigurationError(
            f"{owner}.{name} must be finite and >= 0, got {value!r}", name, value
        )


def _finite_tuple(owner: str, name: str, value, n: int) -> None:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigurationError(
            f"{owner}.{name} must be {n} finite numbers, got {value!r}", name, value
        )


def strain_gain(modes: int, length: float, position: float, height: float) -> np.ndarray:
    """Bending strain per unit modal coordinate at ``position`` along a beam.

    With the sine modes ``w(s) = sum_k sin(k pi s / d) delta_k`` the surface strain is
    ``eps = (h/2) w''(s) = -(h/2) sum_k (k pi / d)^2 sin(k pi s / d) delta_k``.

    Parameters
    ----------
    modes : int
    length : float
        Beam length ``d`` in m.
    position : float
        Distance ``s`` of the gauge from the beam's root in m.
    height : float
        Section height ``h`` in m.

    Returns
    -------
    numpy.ndarray
        ``(modes,)``: ``-(h/2) (k pi/d)^2 sin(k pi s/d)``.
    """
    k = np.arange(1, modes + 1)
    return -(height / 2) * (k * np.pi / length) ** 2 * np.sin(k * np.pi * position / length)


def platform_acceleration(plant: FlexibleBoom) -> ca.Function:
    """The platform's acceleration ``a(x, u, p)`` in the world frame (m/s^2).

    ``r = platform(x, p)`` depends on the coordinates ``q``; ``a = J q'' + (dJ/dt) q'``
    with ``J = dr/dq`` (CasADi Jacobian) and ``q''`` the model's accelerations
    (``dynamics(x, u, p)``).
    """
    nc = plant.n_coordinates
    xs = ca.SX.sym("x", plant.n_states)
    us = ca.SX.sym("u", plant.n_inputs)
    ps = ca.SX.sym("p", plant.n_params)
    q, dq = xs[:nc], xs[nc:]
    r = plant.platform(xs, ps)
    v = ca.mtimes(ca.jacobian(r, q), dq)
    ddq = plant.dynamics(xs, us, ps)[nc:]
    a = ca.mtimes(ca.jacobian(r, q), ddq) + ca.jtimes(v, q, dq)
    return ca.Function("platform_acceleration", [xs, us, ps], [a], ["x", "u", "p"], ["a"])


@dataclass(frozen=True)
class JointEncoders:
    """Absolute encoders on every joint: ``theta1``, ``theta2`` ... (rad), quantized.

    Parameters
    ----------
    counts_per_rev : int
        Resolution (default ``2**17``): the reading is rounded to ``2 pi / counts``.
    noise_std : float
        Electrical noise in rad before quantization (default 0).
    rate_hz : float
        Sample rate (default 1 kHz).
    n_joints : int
        Joints of the boom (default 2).
    """

    counts_per_rev: int = 2**17
    noise_std: float = 0.0
    rate_hz: float = 1000.0
    n_joints: int = 2

    def __post_init__(self) -> None:
        if not (isinstance(self.counts_per_rev, int) and self.counts_per_rev >= 2):
            raise ConfigurationError(
                f"JointEncoders.counts_per_rev must be an integer >= 2, got "
                f"{self.counts_per_rev!r}",
                "counts_per_rev",
                self.counts_per_rev,
            )
        _nonneg("JointEncoders", "noise_std", self.noise_std)
        _positive("JointEncoders", "rate_hz", self.rate_hz)
        object.__setattr__(self, "n_joints", _count("JointEncoders", self.n_joints))

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(f"theta{i}" for i in range(1, self.n_joints + 1))

    def expressions(self, plant, x, u, p, nc):
        _match("JointEncoders", self.n_joints, plant, "encoders")
        return [x[i] for i in range(self.n_joints)]

    def noise(self) -> np.ndarray:
        return np.full(self.n_joints, float(self.noise_std))

    def bias_vector(self) -> np.ndarray:
        return np.zeros(self.n_joints)

    def quantum(self) -> np.ndarray:
        return np.full(self.n_joints, 2 * np.pi / self.counts_per_rev)


@dataclass(frozen=True)
class StrainGauges:
    """A strain gauge near each section's root: bending strain ``(h/2) w''(s_g)``.

    One gauge per section (``strain1`` ... ``strainN``); their number is the length of
    ``position`` (two by default, the paper's beams).

    Parameters
    ----------
    position : tuple of float
        Gauge positions from the sections' roots as fractions of their lengths
        (default 0.1: 0.75 m and 0.85 m on Table 1's beams; the sine modes' curvature
        vanishes at the pinned root itself).
    section_height : tuple of float
        Section heights ``h`` in m (default 0.5 m and 0.4 m,
        :func:`default_section_heights`).
    noise_std : float
        Strain noise (default 1e-7, 0.1 microstrain: a bridge amplifier at 1 kHz).
    bias : tuple of float
        Zero offsets (default 0: the bridges are zeroed at installation).
    resolution : float
        Quantization of the strain reading (default 1e-8).
    rate_hz : float
    """

    position: tuple = (0.1, 0.1)
    section_height: tuple = (0.5, 0.4)
    noise_std: float = 1e-7
    bias: tuple = (0.0, 0.0)
    resolution: float = 1e-8
    rate_hz: float = 1000.0

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(f"strain{i}" for i in range(1, len(self.position) + 1))

    def __post_init__(self) -> None:
        n = np.size(self.position)
        if n < 1 or np.ndim(self.position) != 1:
            raise ConfigurationError(
                f"StrainGauges.position must be one fraction per section, got {self.position!r}",
                "position",
                self.position,
            )
        _finite_tuple("StrainGauges", "position", self.position, n)
        _finite_tuple("StrainGauges", "section_height", self.section_height, n)
        _finite_tuple("StrainGauges", "bias", self.bias, n)
        for i, s in enumerate(self.position):
            if not 0 < s < 1:
                raise ConfigurationError(
                    f"StrainGauges.position[{i}] must be a fraction in (0, 1), got {s!r}",
                    "position",
                    self.position,
                )
        for h in self.section_height:
            _positive("StrainGauges", "section_height", h)
        _nonneg("StrainGauges", "noise_std", self.noise_std)
        _nonneg("StrainGauges", "resolution", self.resolution)
        _positive("StrainGauges", "rate_hz", self.rate_hz)

    def expressions(self, plant, x, u, p, nc):
        n = len(self.position)
        _match("StrainGauges", n, plant, "gauges")
        out = []
        # the lengths lead the parameter vector of either boom; the modes of section i
        # are the layout's i-th slice (2 + i m ... for the two-beam boom)
        for beam, sl in enumerate(plant.layout.mode_slices):
            d = p[beam]
            s = self.position[beam] * d
            h = self.section_height[beam]
            deltas = x[sl]
            m = sl.stop - sl.start
            out.append(
                sum(
                    -(h / 2) * (k * ca.pi / d) ** 2 * ca.sin(k * ca.pi * s / d) * deltas[k - 1]
                    for k in range(1, m + 1)
                )
            )
        return out

    def noise(self) -> np.ndarray:
        return np.full(len(self.position), float(self.noise_std))

    def bias_vector(self) -> np.ndarray:
        return np.asarray(self.bias, dtype=float)

    def quantum(self) -> np.ndarray:
        return np.full(len(self.position), float(self.resolution))


@dataclass(frozen=True)
class PlatformIMU:
    """An IMU on the platform (tip of the last section), in the platform frame, gravity
    included.

    The frame turns with the last section, ``N`` (beam 2 of the paper; x along it, y
    normal to it): the accelerometer reads the specific force ``f = R(theta_N)^T (a - g)``
    with ``g = [0, -g]`` (at rest it reads ``g`` upwards) and the gyro reads
    ``theta_N'``.

    Parameters
    ----------
    accel_noise_std : float
        m/s^2 per sample (default 0.01).
    gyro_noise_std : float
        rad/s per sample (default 5e-4).
    accel_bias : (float, float)
        m/s^2 (default 0.003, -0.002: a few mg, uncalibrated).
    gyro_bias : float
        rad/s (default 2e-4).
    rate_hz : float
    """

    accel_noise_std: float = 0.01
    gyro_noise_std: float = 5e-4
    accel_bias: tuple = (0.003, -0.002)
    gyro_bias: float = 2e-4
    rate_hz: float = 1000.0

    channels = ("accel_x", "accel_y", "gyro_z")

    def __post_init__(self) -> None:
        _nonneg("PlatformIMU", "accel_noise_std", self.accel_noise_std)
        _nonneg("PlatformIMU", "gyro_noise_std", self.gyro_noise_std)
        _finite_tuple("PlatformIMU", "accel_bias", self.accel_bias, 2)
        if not math.isfinite(self.gyro_bias):
            raise ConfigurationError(
                f"PlatformIMU.gyro_bias must be finite, got {self.gyro_bias!r}",
                "gyro_bias",
                self.gyro_bias,
            )
        _positive("PlatformIMU", "rate_hz", self.rate_hz)

    def expressions(self, plant, x, u, p, nc):
        a = platform_acceleration(plant)(x, u, p)
        last = plant.n_joints - 1
        th = x[last]
        # the gravity is the last entry of either boom's parameter vector
        ax, ay = a[0], a[1] + p[plant.n_params - 1]
        fx = ca.cos(th) * ax + ca.sin(th) * ay
        fy = -ca.sin(th) * ax + ca.cos(th) * ay
        return [fx, fy, x[nc + last]]

    def noise(self) -> np.ndarray:
        return np.array([self.accel_noise_std] * 2 + [self.gyro_noise_std], dtype=float)

    def bias_vector(self) -> np.ndarray:
        return np.array([*self.accel_bias, self.gyro_bias], dtype=float)

    def quantum(self) -> np.ndarray:
        return np.zeros(3)


@dataclass(frozen=True)
class CylinderTransducers:
    """Length transducers on every cylinder (cylinder boom only): ``length1`` ... in m.

    Parameters
    ----------
    noise_std : float
        m (default 5e-5).
    resolution : float
        Quantization in m (default 1e-5).
    rate_hz : float
    n_joints : int
        Cylinders, one per joint (default 2).
    """

    noise_std: float = 5e-5
    resolution: float = 1e-5
    rate_hz: float = 1000.0
    n_joints: int = 2

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(f"length{i}" for i in range(1, self.n_joints + 1))

    def __post_init__(self) -> None:
        _nonneg("CylinderTransducers", "noise_std", self.noise_std)
        _nonneg("CylinderTransducers", "resolution", self.resolution)
        _positive("CylinderTransducers", "rate_hz", self.rate_hz)
        object.__setattr__(self, "n_joints", _count("CylinderTransducers", self.n_joints))

    def expressions(self, plant, x, u, p, nc):
        if plant.cylinder_lengths is None:
            raise ConfigurationError(
                "CylinderTransducers need a cylinder-actuated plant (actuation='cylinders')",
                "sensors",
                "cylinder",
            )
        _match("CylinderTransducers", self.n_joints, plant, "cylinders")
        L = plant.cylinder_lengths(x, p)
        return [L[i] for i in range(self.n_joints)]

    def noise(self) -> np.ndarray:
        return np.full(self.n_joints, float(self.noise_std))

    def bias_vector(self) -> np.ndarray:
        return np.zeros(self.n_joints)

    def quantum(self) -> np.ndarray:
        return np.full(self.n_joints, float(self.resolution))


# numpy's SeedSequence (numpy/random/bit_generator.pyx) and PCG64 seeding constants
_MASK32 = 0xFFFFFFFF
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_PCG_MULT = (2549297995355413924 << 64) | 4865540595714422341
_MASK128 = (1 << 128) - 1


def _uint32_words(n: int) -> list[int]:
    """numpy's ``_int_to_uint32_array``: the little-endian 32-bit words of ``n >= 0``."""
    words = [] if n else [0]
    while n > 0:
        words.append(n & _MASK32)
        n >>= 32
    return words


def _pcg64_seeds(seed: int, ks: np.ndarray) -> np.ndarray:
    """``(len(ks), 4)`` uint64: ``SeedSequence([seed, k]).generate_state(4, uint64)`` for
    every ``k`` (each below ``2**32``), vectorized over ``k`` (the same uint32 hash as
    numpy's SeedSequence with its pool of 4 words)."""
    n = ks.size
    entropy = [np.full(n, w, dtype=np.uint32) for w in _uint32_words(seed)]
    entropy.append(ks.astype(np.uint32))
    hc = [_INIT_A]

    def hashmix(v):
        v = v ^ np.uint32(hc[0])
        hc[0] = (hc[0] * _MULT_A) & _MASK32
        v = v * np.uint32(hc[0])
        return v ^ (v >> np.uint32(16))

    def mix(x, y):
        r = np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y
        return r ^ (r >> np.uint32(16))

    zero = np.zeros(n, dtype=np.uint32)
    mixer = [hashmix(entropy[i] if i < len(entropy) else zero) for i in range(4)]
    for src in range(4):
        for dst in range(4):
            if src != dst:
                mixer[dst] = mix(mixer[dst], hashmix(mixer[src]))
    for src in range(4, len(entropy)):
        for dst in range(4):
            mixer[dst] = mix(mixer[dst], hashmix(entropy[src]))
    hb, words = _INIT_B, []
    for i in range(8):
        v = mixer[i % 4] ^ np.uint32(hb)
        hb = (hb * _MULT_B) & _MASK32
        v = v * np.uint32(hb)
        words.append(v ^ (v >> np.uint32(16)))
    out = np.empty((n, 4), dtype=np.uint64)
    for j in range(4):  # little-endian pairs of words
        out[:, j] = words[2 * j].astype(np.uint64) | (words[2 * j + 1].astype(np.uint64) << 32)
    return out


def _standard_normals(seed: int, k_start: int, n: int, m: int) -> np.ndarray:
    """``(n, m)``: row ``i`` is ``default_rng([seed, k_start + i]).standard_normal(m)``.

    numpy draws the normals (one PCG64 generator whose state is set per row); the
    per-row seeding, which costs most of ``default_rng``, is :func:`_pcg64_seeds` and
    PCG64's own set-up (``state = 0; inc = 2 initseq + 1; step; state += initstate;
    step``). The first and last rows are checked against ``default_rng`` itself; on a
    mismatch (another numpy) every row is drawn by ``default_rng``."""
    out = np.empty((n, m))

    def direct(i):
        return np.random.default_rng([seed, k_start + i]).standard_normal(m)

    if n == 0:
        return out
    ks = np.arange(k_start, k_start + n, dtype=np.int64)
    if seed < 0 or k_start < 0 or ks[-1] >= 2**32:
        for i in range(n):
            out[i] = direct(i)
        return out
    bits = np.random.PCG64(0)
    gen = np.random.Generator(bits)
    st = {"bit_generator": "PCG64", "state": {}, "has_uint32": 0, "uinteger": 0}
    for i, (s0, s1, i0, i1) in enumerate(_pcg64_seeds(seed, ks).tolist()):
        inc = (((i0 << 64) | i1) << 1 | 1) & _MASK128
        state = ((inc + ((s0 << 64) | s1)) * _PCG_MULT + inc) & _MASK128
        st["state"] = {"state": state, "inc": inc}
        bits.state = st
        out[i] = gen.standard_normal(m)
    if not (np.array_equal(out[0], direct(0)) and np.array_equal(out[-1], direct(n - 1))):
        for i in range(n):
            out[i] = direct(i)
    return out


_H_CACHE: dict = {}
_H_COMPILED: dict = {}
_NOISE_TABLES: dict = {}  # (seed, channels, k_start, n) -> standard normals (read-only)
_NOISE_TABLES_KEPT = 8


@dataclass(frozen=True)
class Measurement:
    """What the simulator hands a controller with sensors at one sample.

    Parameters
    ----------
    y : numpy.ndarray
        The readings of every channel (:meth:`SensorSet.measure` of the true plant's
        ``h(x, u, p)``); only the channels in ``available`` reported at this sample.
    available : numpy.ndarray
        Indices of the channels that report at this sample (:meth:`SensorSet.available`).
    u : numpy.ndarray
        The input the plant received over the last period (the readings depend on it),
        after the simulator's input limits.
    k : int
        The sample's index (its noise is drawn from ``default_rng([seed, k])``).
    input_limits : numpy.ndarray or None
        The limits the simulator clips the controller's input to (None: none), so that an
        estimator predicts with the input the plant will receive.
    """

    y: np.ndarray
    available: np.ndarray
    u: np.ndarray
    k: int
    input_limits: np.ndarray | None = None


@dataclass(frozen=True)
class SensorSet:
    """The sensors of a scenario: channels, rates, noise, bias, quantization.

    Parameters
    ----------
    name : str
    sensors : tuple
        Sensor objects (:class:`JointEncoders`, :class:`StrainGauges`,
        :class:`PlatformIMU`, :class:`CylinderTransducers`); empty for ``"full-state"``.
    seed : int
        Seed of the measurement noise (sample ``k`` draws from
        ``default_rng([seed, k])``).

    Notes
    -----
    The set is sampled at its fastest sensor's rate; every sensor's rate must divide it
    (a slower sensor reports every ``n``-th sample, :meth:`available`).
    """

    name: str = "standard"
    sensors: tuple = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int):
            raise ConfigurationError(
                f"SensorSet.seed must be an integer, got {self.seed!r}", "seed", self.seed
            )
        if self.sensors:
            base = self.rate_hz
            for s in self.sensors:
                ratio = base / s.rate_hz
                if abs(ratio - round(ratio)) > 1e-9:
                    raise ConfigurationError(
                        f"SensorSet: {type(s).__name__}.rate_hz {s.rate_hz!r} must divide the "
                        f"set's rate {base!r}",
                        "rate_hz",
                        s.rate_hz,
                    )

    @property
    def is_full_state(self) -> bool:
        """True for today's behaviour: the controller reads the state itself."""
        return not self.sensors

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c for s in self.sensors for c in s.channels)

    @property
    def n_outputs(self) -> int:
        return len(self.channels)

    @property
    def rate_hz(self) -> float:
        """The set's sample rate: its fastest sensor's."""
        if not self.sensors:
            raise ValueError("the full-state set has no sample rate")
        return max(s.rate_hz for s in self.sensors)

    @property
    def sample_period(self) -> float:
        return 1.0 / self.rate_hz

    def _per_channel(self, method: str) -> np.ndarray:
        return np.concatenate([getattr(s, method)() for s in self.sensors])

    @property
    def noise_std(self) -> np.ndarray:
        return self._per_channel("noise")

    @property
    def bias(self) -> np.ndarray:
        return self._per_channel("bias_vector")

    @property
    def quantum(self) -> np.ndarray:
        return self._per_channel("quantum")

    def noise_covariance(self) -> np.ndarray:
        """``R = diag(noise_std^2 + quantum^2 / 12)``: noise and quantization, the
        filter's measurement covariance (biases are not in it: they are unknown)."""
        return np.diag(self.noise_std**2 + self.quantum**2 / 12.0)

    def dividers(self) -> np.ndarray:
        """Per channel: the sensor reports every ``n``-th sample of the set."""
        base = self.rate_hz
        return np.concatenate(
            [np.full(len(s.channels), int(round(base / s.rate_hz))) for s in self.sensors]
        )

    def available(self, k: int) -> np.ndarray:
        """Indices of the channels that report at sample ``k``."""
        return np.flatnonzero(int(k) % self.dividers() == 0)

    def measurement_function(self, plant: FlexibleBoom) -> ca.Function:
        """``h(x, u, p) -> y``: the noiseless, unbiased readings (CasADi), cached per
        plant variant and sensor set."""
        if self.is_full_state:
            raise ValueError("the full-state set has no measurement function")
        key = (plant.variant, self.sensors)
        if key not in _H_CACHE:
            nc = plant.n_coordinates
            xs = ca.SX.sym("x", plant.n_states)
            us = ca.SX.sym("u", plant.n_inputs)
            ps = ca.SX.sym("p", plant.n_params)
            y = []
            for s in self.sensors:
                y.extend(s.expressions(plant, xs, us, ps, nc))
            _H_CACHE[key] = ca.Function(
                "measurement", [xs, us, ps], [ca.vertcat(*y)], ["x", "u", "p"], ["y"]
            )
        return _H_CACHE[key]

    def compiled_measurement(self, plant: FlexibleBoom):
        """:meth:`measurement_function` compiled to C (cached per plant variant and set;
        the function itself where nothing compiles)."""
        key = (plant.variant, self.sensors)
        if key not in _H_COMPILED:
            h = self.measurement_function(plant)
            _H_COMPILED[key] = compiled_functions([h], "sensors")[0]
        return _H_COMPILED[key]

    def read(self, h, x, u, p, k: int, input_limits=None) -> Measurement:
        """The :class:`Measurement` of sample ``k``: ``h(x, u, p)`` (a function of
        :meth:`compiled_measurement`) with the noise, bias and quantization of
        :meth:`measure`."""
        y = self.measure(np.asarray(h(x, u, p)).ravel(), k)
        return Measurement(y, self.available(k), np.asarray(u, dtype=float), int(k), input_limits)

    def measure(self, y_true, k: int) -> np.ndarray:
        """The readings of sample ``k``: ``y_true`` plus bias and seeded noise, quantized."""
        y = np.asarray(y_true, dtype=float).ravel()
        rng = np.random.default_rng([int(self.seed), int(k)])
        y = y + self.bias + self.noise_std * rng.standard_normal(y.size)
        q = self.quantum
        return np.where(q > 0, np.round(y / np.where(q > 0, q, 1.0)) * q, y)

    def noise_table(self, k_start: int, n: int) -> np.ndarray:
        """The noise :meth:`measure` adds at samples ``k_start .. k_start + n - 1``,
        one row each (``noise_std`` times the standard normals of ``default_rng([seed,
        k])``): what the compiled sampled loop reads instead of drawing them itself.

        The normals are numpy's own (:func:`_standard_normals`: the per-sample seeding
        vectorized, about 4 us a sample instead of ``default_rng``'s 17 us), and the table
        of the last few ``(seed, channels, k_start, n)`` is kept (read-only): the runs of
        a study share their sensors' seed."""
        key = (int(self.seed), self.n_outputs, int(k_start), int(n))
        normals = _NOISE_TABLES.get(key)
        if normals is None:
            normals = _standard_normals(int(self.seed), int(k_start), int(n), self.n_outputs)
            normals.flags.writeable = False
            while len(_NOISE_TABLES) >= _NOISE_TABLES_KEPT:
                _NOISE_TABLES.pop(next(iter(_NOISE_TABLES)))
            _NOISE_TABLES[key] = normals
        return self.noise_std * normals

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "channels": list(self.channels),
            "rate_hz": None if self.is_full_state else self.rate_hz,
            "seed": self.seed,
        }


def _boom_sections(boom) -> tuple[int, tuple[float, ...]]:
    """Joints and strain-gauge section heights of ``boom`` (see :func:`sensor_set`)."""
    from .model.spec import BoomSpec

    if boom is None:
        return 2, DEFAULT_SECTION_HEIGHTS
    if isinstance(boom, BoomSpec):
        n = boom.n_sections
        fallback = default_section_heights(n)
        heights = tuple(
            fallback[i] if s.height is None else float(s.height)
            for i, s in enumerate(boom.sections)
        )
        return n, heights
    if isinstance(boom, (int, np.integer)) and not isinstance(boom, bool):
        n = _count("sensor_set(boom=...)", boom)
        return n, default_section_heights(n)
    n = getattr(boom, "n_joints", None)
    if isinstance(n, (int, np.integer)) and n >= 1:
        return int(n), default_section_heights(int(n))
    raise ConfigurationError(
        "sensor_set: boom must be a BoomSpec, a plant (FlexibleBoom, PlantVariant) or a "
        f"number of joints, got {boom!r}",
        "boom",
        boom,
    )


def sensor_set(
    name: str = "full-state", seed: int = 0, rate_hz: float | None = None, *, boom=None
) -> SensorSet:
    """A named sensor set.

    Parameters
    ----------
    name : {"full-state", "standard", "encoders", "cylinder"}
        ``"full-state"``: the controller reads the state (today's behaviour);
        ``"standard"``: joint encoders, strain gauges near the beam roots and a platform
        IMU; ``"encoders"``: the joint angles only; ``"cylinder"``: cylinder lengths and
        joint encoders (cylinder boom).
    seed : int
        Noise seed.
    rate_hz : float, optional
        Sample rate of every sensor (default 1 kHz).
    boom : BoomSpec, FlexibleBoom, PlantVariant or int, optional
        The boom the set is on (default: the paper's two beams): an encoder per joint,
        a gauge per section and a transducer per cylinder. A
        :class:`~workbench.model.spec.BoomSpec` gives the gauges its sections'
        ``height`` (:func:`default_section_heights` where it has none); a plant or a
        number of joints uses the default heights.

    Raises
    ------
    ConfigurationError
        For an unknown name (``field="sensors"``) or an invalid ``boom``.
    """
    if name not in SENSOR_SETS:
        raise ConfigurationError(
            f"unknown sensor set {name!r}; choose from {list(SENSOR_SETS)}", "sensors", name
        )
    kw = {} if rate_hz is None else {"rate_hz": float(rate_hz)}
    n, heights = _boom_sections(boom)
    if name == "full-state":
        return SensorSet(name, (), seed)
    enc = JointEncoders(**kw) if n == 2 else JointEncoders(n_joints=n, **kw)
    if name == "standard":
        if n == 2 and heights == DEFAULT_SECTION_HEIGHTS:
            gauges = StrainGauges(**kw)
        else:
            gauges = StrainGauges((0.1,) * n, heights, bias=(0.0,) * n, **kw)
        return SensorSet(name, (enc, gauges, PlatformIMU(**kw)), seed)
    if name == "encoders":
        return SensorSet(name, (enc,), seed)
    cyl = CylinderTransducers(**kw) if n == 2 else CylinderTransducers(n_joints=n, **kw)
    return SensorSet(name, (cyl, enc), seed)
