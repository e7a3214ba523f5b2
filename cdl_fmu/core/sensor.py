"""Pose sensor: what the observer and the controller measure of the true pose.

The paper's observer takes the pose as measured exactly and continuously; its remark that the
ability to decrease epsilon "will be limited by practical factors such as measurement noise and
sampling rates" is modelled here. One sensor per vehicle:

    y_n      = q(p(t_n) + sigma * z_n)                  sample n at t_n = n T (T = 0: every step)
    y(t)     = y_{n(t) - L}                             held between samples, L samples late
    q_c(a)   = delta_c round(a / delta_c)               per channel, delta_c = 0: no quantization

with p = (x, y, theta), sigma = (sigma_x, sigma_y, sigma_theta) and z_n three standard normal draws
per sample. Before L samples exist the first one is held.

Random numbers: each vehicle has its own stream, ``PCG64(SeedSequence(seed, spawn_key=(stream,)))``
(NumPy's independent-streams construction), and every sample draws three normals whatever sigma is,
so runs that differ only in sigma see the same z_n: common random numbers, which make a sweep over the
noise level smooth. The generator's state is part of the sensor's state (:meth:`PoseSensorModel.state`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ParameterError, _nonnegative

__all__ = ["SensorParams", "PoseSensorModel", "quantize"]


@dataclass(frozen=True)
class SensorParams:
    """Noise standard deviations [m, m, rad], sampling period T [s] (0: every communication step),
    quantization steps [m, m, rad] (0: none), latency L [samples], seed and stream of the generator."""

    noise_std_x: float = 0.0
    noise_std_y: float = 0.0
    noise_std_theta: float = 0.0
    period: float = 0.0
    quant_x: float = 0.0
    quant_y: float = 0.0
    quant_theta: float = 0.0
    latency: int = 0
    seed: int = 0
    stream: int = 0

    def validate(self) -> "SensorParams":
        _nonnegative(self, "noise_std_x", "noise_std_y", "noise_std_theta", "period", "quant_x", "quant_y",
                     "quant_theta")
        for name in ("latency", "seed", "stream"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 0):
                raise ParameterError(f"{name} must be an integer >= 0 (got {value!r})")
        return self

    @property
    def sigma(self) -> np.ndarray:
        return np.array([self.noise_std_x, self.noise_std_y, self.noise_std_theta])

    @property
    def delta(self) -> np.ndarray:
        return np.array([self.quant_x, self.quant_y, self.quant_theta])


def quantize(a: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """q_c(a) = delta_c round(a / delta_c) per channel; a channel with delta_c = 0 is passed through."""
    out = np.array(a, dtype=float)
    on = delta > 0
    out[on] = delta[on] * np.round(out[on] / delta[on])
    return out


class PoseSensorModel:
    """One vehicle's sensor, advanced by communication points (see the module docstring).

    ``measure(t, pose)`` gives y(t) for the true pose at t; calling it again at the same t (a new
    input value) reuses that instant's noise, so the result depends on the inputs only, never on how
    often a host reads. ``advance(t)`` moves to the next communication point.
    """

    def __init__(self, p: SensorParams, t0: float = 0.0):
        self.p = p.validate()
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(p.seed, spawn_key=(p.stream,))))
        self.sigma, self.delta = p.sigma, p.delta
        self.t = float(t0)
        self.n_next = 0          # index of the next sample instant
        self.z = np.zeros(3)     # the normal draws of the sample at self.t, if one is taken there
        self.sampled_at = None   # the time of the last sample taken
        self.samples: list = []  # the last L + 1 samples, newest last
        self.held = np.zeros(3)

    def _due(self, t: float) -> bool:
        if self.p.period == 0.0:
            return self.sampled_at is None or t > self.sampled_at
        due_at = self.n_next * self.p.period
        return t >= due_at - 1e-9 * max(1.0, abs(due_at)) and (self.sampled_at is None or t > self.sampled_at)

    def measure(self, t: float, pose) -> np.ndarray:
        """y(t) for the true pose p(t) (a sample is taken when t is a sample instant)."""
        pose = np.asarray(pose, dtype=float)
        if self._due(t):  # a new sample instant: draw its noise once
            self.z = self.rng.standard_normal(3)
            self.sampled_at = t
            if self.p.period > 0.0:
                self.n_next = int(math.floor(t / self.p.period + 1e-9)) + 1
            self.samples.append(None)
            if len(self.samples) > self.p.latency + 1:
                self.samples.pop(0)
        if self.sampled_at == t:  # (re)compute this instant's sample from the current input
            self.samples[-1] = quantize(pose + self.sigma * self.z, self.delta)
        self.held = self.samples[0]  # L samples late; the first sample until L more exist
        return self.held

    def advance(self, t_next: float) -> None:
        self.t = float(t_next)

    # -------------------------------------------------------------- state
    def state(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "t": self.t, "n_next": self.n_next, "z": self.z.copy(),
                "sampled_at": self.sampled_at, "samples": [s.copy() for s in self.samples],
                "held": self.held.copy()}

    def restore(self, s: dict) -> None:
        self.rng.bit_generator.state = s["rng"]
        self.t, self.n_next = float(s["t"]), int(s["n_next"])
        self.z = np.asarray(s["z"], dtype=float).copy()
        self.sampled_at = None if s["sampled_at"] is None else float(s["sampled_at"])
        self.samples = [np.asarray(x, dtype=float).copy() for x in s["samples"]]
        self.held = np.asarray(s["held"], dtype=float).copy()
