"""Several sensors read together, each at its own rate: :class:`SensorSuite`.

A suite is a :class:`~tenseg_gym.sensing.sensors.Sensor` whose reading is its members'
readings concatenated (member by member) and whose Jacobian is theirs stacked. Each
member has a sampling rate (Hz; None: every step). At step k of an episode (time k dt) a
member is sampled when a sampling instant of its rate falls in (t_{k-1}, t_k] (and always
at k = 0); a member not sampled gives NaN readings, which every estimator treats as a
dropout (``estimators.base``). :meth:`SensorSuite.sampled` gives that pattern.

Members that need the held control (accelerometers, ``uses_control``) get ``u``; members
with a constant per-episode offset (gyroscope bias, ``draw_offset``) get theirs drawn at
reset; members that read the ground's contact state (accelerometers on the ground,
``uses_contact_state``) get it as ``contact_state=``. A member's reading may be of any
kind that is a float: a member that ``reads_itself`` (the contact switches,
:class:`~tenseg_gym.sensing.contact.ContactSensor`) gives its whole block from
``read_block`` (no white noise), from the uniforms of stream ``OUTLIERS``.

Noise in the envs and rollouts (:meth:`SensorSuite.read`): from the counter-based
generator of :mod:`tenseg_gym.physics.philox`, under the copy's episode key at the
episode step, so that a copy's readings depend only on its key and step (single env ==
vector env): white noise from stream ``READINGS`` (as for a plain sensor), range
outliers from uniforms of stream ``OUTLIERS`` (Phi of its normals: the first p are the
hit draws, the next p the excess draws), and the constant offsets from stream
``OFFSETS`` at step 0. :meth:`SensorSuite.measure` is the same reading with draws from a
``np.random.Generator`` (one configuration, for tests and scripts).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr

from ..physics.model import TensegrityModel
from ..physics.philox import OFFSETS, OUTLIERS, READINGS, scaled_normals_batch
from .contact import ContactSensor
from .inertial import Accelerometer, Gyroscope
from .ranging import RangeSensor
from .sensors import SENSOR_NAMES, SENSORS, CableLengthSensor, Sensor


class SensorSuite(Sensor):
    """Sensors read together at their own rates (module docstring).

    Args:
        sensors: the member sensors, in reading order (non-empty).
        rates: one sampling rate per member, Hz, or None for every step (default: every
            member every step).

    ``noise_std`` of the suite, when set (the envs set one for sensors given by name),
    overrides every member's; by default each member's own noise applies.
    """

    name = "suite"

    def __init__(
        self, sensors: Sequence[Sensor], rates: Sequence[float | None] | None = None
    ) -> None:
        super().__init__(0.0)
        sensors = list(sensors)
        if not sensors or not all(isinstance(s, Sensor) for s in sensors):
            raise ValueError(f"sensors must be a non-empty list of Sensor, got {sensors!r}")
        rates = [None] * len(sensors) if rates is None else list(rates)
        if len(rates) != len(sensors):
            raise ValueError(f"rates has {len(rates)} entries for {len(sensors)} sensors")
        for rate in rates:
            if rate is not None and not (
                isinstance(rate, int | float) and np.isfinite(rate) and rate > 0
            ):
                raise ValueError(f"rates must be > 0 Hz or None, got {rate!r}")
        self.sensors = sensors
        self.rates = rates
        self.noise_std = None  # members' own noise (see the class docstring)
        self.sees_com = any(s.sees_com for s in sensors)
        self.uses_control = any(getattr(s, "uses_control", False) for s in sensors)
        self.uses_contact_state = any(getattr(s, "uses_contact_state", False) for s in sensors)
        self.constant_jacobian = all(s.constant_jacobian for s in sensors)

    def _sizes(self, model: TensegrityModel) -> list[int]:
        return [s.dim(model) for s in self.sensors]

    def dim(self, model: TensegrityModel) -> int:
        return sum(self._sizes(model))

    def std(self, model: TensegrityModel) -> np.ndarray:
        if self.noise_std is not None:
            return np.broadcast_to(
                np.asarray(self.noise_std, dtype=float), (self.dim(model),)
            ).copy()
        return np.concatenate([s.std(model) for s in self.sensors])

    def _call(self, sensor: Sensor, method: str, model, r, v, u, contact_state=None):
        options = {}
        if getattr(sensor, "uses_control", False):
            options["u"] = u
        if getattr(sensor, "uses_contact_state", False):
            options["contact_state"] = contact_state
        return getattr(sensor, method)(model, r, v, **options)

    def value(self, model, r, v, u=None, contact_state=None):
        """(..., p) the members' readings; ``u`` goes to the members that read the held
        control, ``contact_state`` (..., n, dim + 1) to those that read the ground's
        contact state (None: the fresh state of r)."""
        return np.concatenate(
            [self._call(s, "value", model, r, v, u, contact_state) for s in self.sensors],
            axis=-1,
        )

    def jacobian(self, model, r, v, u=None, contact_state=None):
        parts = [self._call(s, "jacobian", model, r, v, u, contact_state) for s in self.sensors]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def anchor_jacobian(self, model, r, v, u=None, contact_state=None):
        """(p, n, dim - 1): d reading / d tangential contact anchor (``contact_state``
        held, its anchors differentiated): the members that read the contact state
        (accelerometers) give theirs, the others zeros."""
        parts = []
        for sensor in self.sensors:
            if hasattr(sensor, "anchor_jacobian"):
                parts.append(self._call(sensor, "anchor_jacobian", model, r, v, u, contact_state))
            elif getattr(sensor, "uses_contact_state", False):
                raise ValueError(
                    f"{sensor.name} reads the contact state but has no anchor_jacobian"
                )
            else:
                parts.append(np.zeros((sensor.dim(model), model.n_nodes, model.dim - 1)))
        return np.concatenate(parts)

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        return np.concatenate([s.reading_bound(model) for s in self.sensors])

    def sampled(self, model: TensegrityModel, step: int, dt: float) -> np.ndarray:
        """(p,) bool: which readings are sampled at step ``step`` (time step dt, s)."""
        if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"step must be a whole number >= 0, got {step!r}")
        if not (isinstance(dt, int | float) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        out = []
        for rate, size in zip(self.rates, self._sizes(model), strict=True):
            if rate is None or step == 0:
                hit = True
            else:  # a sampling instant j / rate in (t_{k-1}, t_k]
                hit = np.floor(step * dt * rate + 1e-9) > np.floor((step - 1) * dt * rate + 1e-9)
            out.append(np.full(size, bool(hit)))
        return np.concatenate(out)

    def draw_offset(self, model: TensegrityModel, rng: np.random.Generator) -> np.ndarray:
        """(p,) the members' constant offsets of one episode (zeros where none)."""
        parts = []
        for sensor in self.sensors:
            draw = getattr(sensor, "draw_offset", None)
            parts.append(draw(model, rng) if draw is not None else np.zeros(sensor.dim(model)))
        return np.concatenate(parts)

    def offset_std(self, model: TensegrityModel) -> np.ndarray:
        """(p,) the members' offset standard deviations (``Sensor.offset_std``)."""
        return np.concatenate([s.offset_std(model) for s in self.sensors])

    def read(
        self,
        model: TensegrityModel,
        r: np.ndarray,
        v: np.ndarray,
        keys: np.ndarray,
        steps: np.ndarray,
        dt: float,
        u: np.ndarray | None = None,
        contact_state: np.ndarray | None = None,
    ) -> np.ndarray:
        """(B, p) noisy readings of B copies r, v (B, n, dim) at episode steps ``steps``
        (B,) int (time step dt, s), copy b under its Philox key ``keys[b]`` ((B, 2)
        uint64), held control u[b] ((B, k) m; None: zeros) and ground contact state
        ``contact_state[b]`` ((B, n, dim + 1); None: fresh): values, white noise,
        outliers (members' own noise only, as :meth:`measure`), the episode's offsets,
        NaN where a member is not sampled (module docstring)."""
        keys = np.ascontiguousarray(keys, dtype=np.uint64).reshape(-1, 2)
        steps = np.asarray(steps, dtype=np.int64).reshape(-1)
        batch = keys.shape[0]
        y = np.array([
            self.value(
                model, r[b], v[b], u=None if u is None else u[b],
                contact_state=None if contact_state is None else contact_state[b],
            )
            for b in range(batch)
        ]).reshape(batch, -1)  # fmt: skip
        p = y.shape[1]
        zero = np.zeros(1)
        noise = np.empty((batch, p))
        scale = np.ascontiguousarray(self.std(model), dtype=np.float64)
        scaled_normals_batch(keys, steps, READINGS, zero, scale, noise)
        y = y + noise
        blocks = list(zip(self.sensors, self._starts(model), self._sizes(model), strict=True))
        outliers = [
            (sensor, a, a + size)
            for sensor, a, size in blocks
            if self.noise_std is None and getattr(sensor, "outlier_rate", 0.0) > 0
        ]
        own = [(s, a, a + size) for s, a, size in blocks if getattr(s, "reads_itself", False)]
        if outliers or own:
            z = np.empty((batch, 2 * p))
            scaled_normals_batch(keys, steps, OUTLIERS, zero, np.ones(1), z)
            uniform = ndtr(z)
            for sensor, a, b in outliers:
                y[:, a:b] = sensor.add_outliers(
                    y[:, a:b], uniform[:, a:b], uniform[:, p + a : p + b]
                )
            for sensor, a, b in own:  # its block as it reads it (a contact switch)
                y[:, a:b] = sensor.read_block(model, r, v, uniform[:, a:b])
        if np.any(self.offset_std(model) > 0):
            y = y + self.episode_offsets(model, keys)
        sampled = np.array([self.sampled(model, int(k), dt) for k in steps]).reshape(batch, p)
        return np.where(sampled, y, np.nan)

    def episode_offsets(self, model: TensegrityModel, keys: np.ndarray) -> np.ndarray:
        """(B, p) the constant offsets (gyroscope biases) of the episodes under Philox keys
        ``keys`` ((B, 2) uint64), in the readings' units: what :meth:`read` adds at every
        step (stream ``OFFSETS`` at step 0; zeros where a member has none)."""
        keys = np.ascontiguousarray(keys, dtype=np.uint64).reshape(-1, 2)
        offset_std = np.ascontiguousarray(self.offset_std(model), dtype=np.float64)
        offsets = np.empty((keys.shape[0], offset_std.size))
        at_start = np.zeros(keys.shape[0], dtype=np.int64)
        scaled_normals_batch(keys, at_start, OFFSETS, np.zeros(1), offset_std, offsets)
        return offsets

    def _starts(self, model: TensegrityModel) -> list[int]:
        sizes = self._sizes(model)
        return [int(v) for v in np.cumsum([0, *sizes[:-1]])]

    def measure(
        self, model, r, v, rng=None, u=None, step=None, dt=None, offset=None, contact_state=None
    ):
        """A noisy reading (p,) of one configuration: each member's ``measure`` (its noise,
        outliers; a member that ``reads_itself`` its ``read_block``), the suite's noise
        instead when ``noise_std`` is set, plus ``offset`` (p,); NaN where a member is not
        sampled at ``step`` (needs ``dt``). ``u``, ``contact_state``: as :meth:`value`."""
        if self.noise_std is not None:  # the suite's noise replaces the members'
            y = self.value(model, r, v, u=u, contact_state=contact_state)
            if rng is not None:
                y = y + self.std(model) * rng.standard_normal(y.shape)
        else:
            parts = []
            for sensor in self.sensors:
                if getattr(sensor, "reads_itself", False):
                    size = sensor.dim(model)
                    draws = np.ones((1, size)) if rng is None else rng.uniform(size=(1, size))
                    r_, v_ = np.asarray(r, dtype=float)[None], np.asarray(v, dtype=float)[None]
                    part = sensor.read_block(model, r_, v_, draws)[0]
                elif getattr(sensor, "uses_control", False):
                    part = self._call(sensor, "value", model, r, v, u, contact_state)
                    if rng is not None:
                        part = part + sensor.std(model) * rng.standard_normal(part.shape)
                else:
                    part = sensor.measure(model, r, v, rng)  # its own noise (and outliers)
                parts.append(part)
            y = np.concatenate(parts, axis=-1)
        if offset is not None:
            y = y + offset
        if step is not None:
            y = np.where(self.sampled(model, step, dt), y, np.nan)
        return y

    def __repr__(self) -> str:
        return f"SensorSuite({self.sensors!r}, rates={self.rates})"


def as_suite(sensor: Sensor, model: TensegrityModel) -> SensorSuite | None:
    """The suite ``sensor`` is read as by the envs and rollouts (:meth:`SensorSuite.read`):
    itself for a suite; a suite of it alone when it needs more than white noise (the
    held control, a constant offset, outliers); None for a plain sensor, read as
    value + white noise."""
    if isinstance(sensor, SensorSuite):
        return sensor
    needs_more = (
        getattr(sensor, "uses_control", False)
        or bool(np.any(sensor.offset_std(model) > 0))
        or getattr(sensor, "outlier_rate", 0.0) > 0
        or getattr(sensor, "reads_itself", False)
    )
    return SensorSuite([sensor]) if needs_more else None


def imu_suite(noise_std: float | None = None) -> SensorSuite:
    """``"imu"``: cable lengths, plus a gyroscope and an accelerometer on every bar, all
    read every step. ``noise_std`` (m) is the cable lengths' (default theirs, 5 mm); the
    gyroscopes read with 0.01 rad/s, the accelerometers with 0.05 m/s^2 (their defaults)."""
    options = {} if noise_std is None else {"noise_std": noise_std}
    return SensorSuite([CableLengthSensor(**options), Gyroscope(), Accelerometer()])


def imu_uwb_suite(noise_std: float | None = None) -> SensorSuite:
    """``"imu+uwb"``: :func:`imu_suite` plus ranges from every node to 4 fixed anchors
    (:func:`~tenseg_gym.sensing.ranging.default_anchors`) with 2 cm noise (UWB)."""
    imu = imu_suite(noise_std)
    return SensorSuite([*imu.sensors, RangeSensor()])


def imu_contact_suite(noise_std: float | None = None) -> SensorSuite:
    """``"imu+contact"``, a rolling robot's own sensors: :func:`imu_suite` (cable lengths,
    gyroscope and accelerometer on every bar) plus contact-aided pseudo-measurements of
    every end cap (:class:`~tenseg_gym.sensing.contact.ContactSensor`, ``"aided"``: height
    2 mm, tangential velocity 0.02 m/s, no flips), all read every step.

    Noise (chosen, not measured on a robot): cable lengths 5 mm (``noise_std``, m),
    gyroscopes 0.01 rad/s, accelerometers 0.05 m/s^2 (the sensors' defaults; a MEMS IMU of
    SUPERball's class is quieter, these leave room for mounting and vibration)."""
    imu = imu_suite(noise_std)
    return SensorSuite([*imu.sensors, ContactSensor()])


SENSOR_NAMES["imu"] = (
    "cable lengths (m) + a gyroscope (rad/s) and an accelerometer (m/s^2) on every bar"
)
SENSOR_NAMES["imu+uwb"] = "imu + ranges from every node to 4 fixed anchors (m), UWB"
SENSOR_NAMES["imu+contact"] = (
    "imu + contact-aided pseudo-measurements of every end cap (height m, tangential "
    "velocity m/s), on the ground"
)
SENSORS["imu"] = (imu_suite, {})
SENSORS["imu+contact"] = (imu_contact_suite, {})
SENSORS["imu+uwb"] = (imu_uwb_suite, {})
