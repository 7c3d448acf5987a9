"""Box sensing for the dodge trials: the simulated 240 Hz optical tracker, and its join with the filter.

The sensor model (:class:`PoseSensor`, the only one): called at every physics step with the true
box pose, it captures a frame at each instant ``t_start + k / rate`` (the pose of the first
physics step at or after it, stamped with that step's time), corrupts it (position
``+ N(0, σ_p²)`` per axis; orientation ``Exp(n) ⊗ q``, ``n ~ N(0, σ_θ²)`` per axis), loses it with
probability ``dropout``, and delivers it ``latency + jitter · (1 + erf(m))/2`` after capture
(``m ~ N(0, 1)``), in capture order. :func:`simulate_measurements` runs the same sensor over a
recorded pose stream.

:class:`BoxSensing` joins the sensor with the error-state Kalman filter of
:mod:`pipeline.controller.tracking` for the trial loop and exposes the estimate as one (13,) vector
``[p, q (w x y z), v, ω]`` at the capture time of the last fused frame;
:func:`pipeline.controller.tracking.predict_state` extrapolates it to the control time.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from pipeline import so3
from pipeline.controller.controller import ObstacleFilter, tracker_config
from pipeline.controller.tracking import TrackerConfig
from pipeline.errors import DataError

__all__ = [
    "BoxSensing",
    "Measurement",
    "MeasurementStream",
    "PoseSensor",
    "simulate_measurements",
    "tracker_sensor",
]


class Measurement(NamedTuple):
    """One optical-tracking frame: capture and arrival time [s], position (3,) [m], orientation (4,)
    ``(w, x, y, z)``."""

    t_capture: float
    t_arrival: float
    position: np.ndarray
    orientation: np.ndarray


class MeasurementStream(NamedTuple):
    """A batch of frames in capture (and arrival) order: ``t_capture`` (M,), ``t_arrival`` (M,) [s],
    ``position`` (M, 3) [m], ``orientation`` (M, 4) ``(w, x, y, z)``."""

    t_capture: np.ndarray
    t_arrival: np.ndarray
    position: np.ndarray
    orientation: np.ndarray


@numba.njit(cache=True)
def _rotate_noise(q: np.ndarray, r: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out = Exp(r) ⊗ q`` (``Exp`` normalised to the last bit)."""
    w, x, y, z = so3.qexp(r[0], r[1], r[2])
    w, x, y, z = so3.qnormalize(w, x, y, z)
    out[0], out[1], out[2], out[3] = so3.qmul(w, x, y, z, q[0], q[1], q[2], q[3])


class PoseSensor:
    """The simulated optical tracker (module docstring): ``observe(t, p, q)`` at every physics step.

    ``rate`` [Hz]; ``latency`` [s]; ``position_noise`` σ_p [m]; ``angle_noise`` σ_θ [rad];
    ``rng`` the only source of randomness (7 normal draws per capture, one uniform more when
    ``dropout`` > 0); ``jitter`` [s] extra delay; ``dropout`` probability of a lost frame;
    ``t_start`` [s] the first capture instant.
    """

    def __init__(
        self,
        rate: float,
        latency: float,
        position_noise: float,
        angle_noise: float,
        rng: np.random.Generator,
        jitter: float = 0.0,
        dropout: float = 0.0,
        t_start: float = 0.0,
    ):
        self.period = 1.0 / rate
        self.latency = latency
        self.jitter = jitter
        self.dropout = dropout
        self.sp = position_noise
        self.sa = angle_noise
        self.rng = rng
        self.t_start = float(t_start)
        self.k = 0
        self._due = self.t_start + self.k * self.period  # the next capture instant
        self.last_arrival = -math.inf
        self.queue: deque[Measurement] = deque()

    @classmethod
    def from_config(cls, config: TrackerConfig, rng: np.random.Generator, t_start: float = 0.0) -> PoseSensor:
        """The sensor of a :class:`~pipeline.controller.tracking.TrackerConfig` (rate, latency, jitter, noise, dropout)."""
        return cls(
            config.rate_hz,
            config.latency_s,
            config.position_noise_std,
            config.orientation_noise_std,
            rng,
            jitter=config.latency_jitter_s,
            dropout=config.dropout_probability,
            t_start=t_start,
        )

    def _capture(self, t: float, position: np.ndarray, quaternion: np.ndarray) -> None:
        self.k = math.floor((t + 1e-9 - self.t_start) / self.period) + 1
        self._due = self.t_start + self.k * self.period
        noise = self.rng.normal(0.0, 1.0, 7)
        if self.dropout > 0 and self.rng.random() < self.dropout:
            return
        p = position + self.sp * noise[:3]
        q = np.empty(4)
        _rotate_noise(quaternion, self.sa * noise[3:6], q)
        arrival = max(self.last_arrival, t + self.latency + self.jitter * (0.5 + 0.5 * math.erf(noise[6])))
        self.last_arrival = arrival
        self.queue.append(Measurement(t, arrival, p, q))

    def observe(self, t: float, position: np.ndarray, quaternion: np.ndarray) -> list[Measurement]:
        """Capture when due; return the frames that have arrived by ``t`` (oldest first)."""
        now = t + 1e-9
        if now >= self._due:
            self._capture(t, position, quaternion)
        queue = self.queue
        if not queue or queue[0].t_arrival > now:
            return []
        out = []
        while queue and queue[0].t_arrival <= now:
            out.append(queue.popleft())
        return out

    def pending(self) -> list[Measurement]:
        """The frames captured but not yet delivered (removed from the queue), oldest first."""
        out = list(self.queue)
        self.queue.clear()
        return out


def simulate_measurements(
    t: npt.ArrayLike,
    position: npt.ArrayLike,
    orientation: npt.ArrayLike,
    config: TrackerConfig,
    rng: np.random.Generator,
    *,
    t_start: float | None = None,
    sign_flip_probability: float = 0.0,
) -> MeasurementStream:
    """The frames :class:`PoseSensor` makes of a recorded true pose stream (all of them, also those
    that would arrive after ``t[-1]``).

    ``t`` (T,) strictly increasing sample times [s] (the sensor is called at each); ``position``
    (T, 3) [m]; ``orientation`` (T, 4) unit quaternions ``(w, x, y, z)``; ``config`` the sensor's
    rate, latency, jitter, noise and dropout; ``rng`` the only source of randomness; ``t_start``
    the first capture instant (default ``t[0]`` plus a random phase in one period);
    ``sign_flip_probability``: a frame reports ``−q`` instead of ``q`` with this probability (drawn
    after the whole stream, so the noise draws do not depend on it).
    """
    T = np.asarray(t, dtype=float).reshape(-1)
    P = np.asarray(position, dtype=float)
    Q = np.asarray(orientation, dtype=float)
    n = T.size
    if n < 2 or P.shape != (n, 3) or Q.shape != (n, 4):
        raise DataError(
            f"true pose stream must be t (T,), position (T, 3), orientation (T, 4) with T >= 2, "
            f"got {T.shape}, {P.shape}, {Q.shape}"
        )
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(P)) and np.all(np.isfinite(Q))):
        raise DataError("true pose stream has non-finite values")
    if np.any(np.diff(T) <= 0):
        raise DataError("true pose stream times must be strictly increasing")
    if not 0.0 <= sign_flip_probability <= 1.0:
        raise DataError(f"sign_flip_probability must be in [0, 1], got {sign_flip_probability}")
    t0 = float(T[0] + rng.random() * config.period_s) if t_start is None else float(t_start)
    sensor = PoseSensor.from_config(config, rng, t_start=t0)
    frames: list[Measurement] = []
    for i in range(n):
        frames.extend(sensor.observe(float(T[i]), P[i], Q[i]))
    frames.extend(sensor.pending())
    m = len(frames)
    q = np.array([f.orientation for f in frames]).reshape(m, 4)
    q[rng.random(m) < sign_flip_probability] *= -1.0
    return MeasurementStream(
        np.array([f.t_capture for f in frames]),
        np.array([f.t_arrival for f in frames]),
        np.array([f.position for f in frames]).reshape(m, 3),
        q,
    )


def tracker_sensor(cfg: Any, rng: np.random.Generator) -> PoseSensor:
    """The simulated tracker of a ``[sensing]`` config (:class:`~pipeline.sim.config.SensingConfig`):
    its rate, latency, jitter, noise and dropout; ``rng`` draws the noise."""
    return PoseSensor(
        cfg.rate,
        cfg.latency,
        cfg.position_noise,
        math.radians(cfg.orientation_noise_deg),
        rng,
        jitter=cfg.latency_jitter,
        dropout=cfg.dropout,
    )


class BoxSensing:
    """Sensor + filter of one box in one loop (the plant's tracker feeding the controller's
    filter, :class:`pipeline.controller.controller.ObstacleFilter`). ``observe(t, p, q)`` at every physics
    step (true pose); returns True when new frames were fused; then :attr:`state` (13,)
    ``[p, q, v, ω]`` is the estimate at :attr:`time` (capture time of the last fused frame; −1
    before the first).

    ``cfg`` is the trial's :class:`~pipeline.sim.config.SensingConfig`; ``rng`` draws the sensor noise.
    """

    def __init__(self, cfg: Any, rng: np.random.Generator):
        self._filter = ObstacleFilter(tracker_config(cfg))
        self._sensor = tracker_sensor(cfg, rng)

    @property
    def state(self) -> np.ndarray:
        return self._filter.state

    @property
    def time(self) -> float:
        return self._filter.time

    def observe(self, t: float, position: np.ndarray, quaternion: np.ndarray) -> bool:
        frames = self._sensor.observe(t, position, quaternion)
        for fr in frames:
            self._filter.update(fr.t_capture, fr.position, fr.orientation)
        return bool(frames)
