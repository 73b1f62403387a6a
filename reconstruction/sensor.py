"""Sensor model: noise-free radiance -> N noisy frames of a static capture.

Per pixel and frame: mean electrons mu = radiance * electrons_per_unit + dark_e,
shot noise e ~ Poisson(mu), clipped at the full well, plus Gaussian read noise
(read_noise_e), converted to digital numbers DN = round(gain * e * (2^bits-1) /
full_well_e), clipped to [0, 2^bits-1]. Frames are returned as float32
fractions of full scale (DN / (2^bits - 1)), the unit of the blob threshold.

Units: radiance is the render's (unitless, 1.0 = `electrons_per_unit` e);
electrons (e); output in fractions of full scale.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Iterator

import numpy as np

from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.scene import from_table

__all__ = ["SensorModel", "frame_rng"]

_BOUNDS: dict[tuple, float | None] = {}  # SensorModel._support_bound, per (model, floor_e, n_sigma)


def frame_rng(seed: int, *ids: str) -> np.random.Generator:
    """A reproducible Generator from an integer seed and stable string ids
    (e.g. capture and camera names; zlib.crc32, independent of PYTHONHASHSEED)."""
    return stable_rng(int(seed) & 0xFFFFFFFF, *ids)


@dataclass
class SensorModel:
    """The sensor model of the scene's [sensor] section.  rig/scene.py's Sensor owns
    the section (keys, defaults, ranges, one-line errors naming the file); this
    model is built from it (prs_mocap.reconstruction.capture.sensor_and_blobs), its checks
    guard direct construction only, and tests/test_scene.py keeps the defaults equal.

    frames: frames per static capture; rate_hz: frame rate (Hz);
    electrons_per_unit: mean electrons per pixel per frame at radiance 1.0;
    full_well_e: saturation (e); read_noise_e: Gaussian read noise sigma (e);
    adc_bits: ADC bit depth; gain: digital multiplier; dark_e: mean dark
    electrons per pixel per frame; noise: False gives noise-free frames (the
    clipped, unquantised expected image) for accuracy studies.
    """

    frames: int = 120
    rate_hz: float = 60.0
    electrons_per_unit: float = 120.0
    full_well_e: float = 200.0
    read_noise_e: float = 2.0
    adc_bits: int = 10
    gain: float = 1.0
    dark_e: float = 0.0
    noise: bool = True

    def __post_init__(self) -> None:
        if int(self.frames) < 1:
            raise ValueError(f"[sensor] frames must be >= 1, got {self.frames}")
        if not 1 <= int(self.adc_bits) <= 16:
            raise ValueError(f"[sensor] adc_bits must be in 1..16, got {self.adc_bits}")
        for k in ("rate_hz", "electrons_per_unit", "full_well_e", "gain"):
            if not float(getattr(self, k)) > 0:
                raise ValueError(f"[sensor] {k} must be > 0, got {getattr(self, k)}")
        for k in ("read_noise_e", "dark_e"):
            if not float(getattr(self, k)) >= 0:
                raise ValueError(f"[sensor] {k} must be >= 0, got {getattr(self, k)}")
        self.frames = int(self.frames)
        self.adc_bits = int(self.adc_bits)

    @classmethod
    def from_dict(cls, d: dict | None, file: str = "<scene>") -> "SensorModel":
        """From the [sensor] table of scene ``file``; an unknown key raises SceneError
        naming the file and the key (the scene loader's own check)."""
        return from_table(cls, d, "sensor", file)

    # ------------------------------------------------------------------ helpers
    @property
    def max_dn(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def dn_per_e(self) -> float:
        return self.gain * self.max_dn / self.full_well_e

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate_hz

    def mean_electrons(self, radiance: np.ndarray) -> np.ndarray:
        return (
            np.maximum(np.asarray(radiance, np.float64), 0.0) * self.electrons_per_unit
            + self.dark_e
        )

    def expected(self, radiance: np.ndarray) -> np.ndarray:
        """Noise-free output (fraction of full scale, float32): clipped, not quantised."""
        e = np.minimum(self.mean_electrons(radiance), self.full_well_e)
        return np.clip(e * self.dn_per_e / self.max_dn, 0.0, 1.0).astype(np.float32)

    def _digitise(self, lam: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """lam: (..., S) mean electrons -> float32 fraction of full scale."""
        e = rng.poisson(lam).astype(np.float32)
        np.minimum(e, np.float32(self.full_well_e), out=e)
        if self.read_noise_e > 0:
            e += rng.standard_normal(e.shape, dtype=np.float32) * np.float32(self.read_noise_e)
        dn = np.rint(e * np.float32(self.dn_per_e))
        np.clip(dn, 0, self.max_dn, out=dn)
        dn *= np.float32(1.0 / self.max_dn)
        return dn

    def support(self, radiance: np.ndarray, floor: float, n_sigma: float = 4.0) -> np.ndarray:
        """Flat indices of pixels that can reach `floor` (fraction of full scale)
        in a frame with more than negligible probability (mean + n_sigma sigma).

        n_sigma = 4: with the default read noise (2 e-) the floor (10 e-) is 5
        read-noise sigmas, so at 5 every dark pixel would qualify and the whole
        frame be simulated; a dark pixel's 4-5 sigma spike (p ~ 3e-5) is a lone
        pixel that no blob gate accepts.

        The test is monotone in the radiance, so one float32 pass against a
        radiance bound (a little below the exact one) picks the candidates and
        the float64 test runs on those only: the same set, ~10x faster."""
        r = np.asarray(radiance).ravel()
        floor_e = floor * self.max_dn / self.dn_per_e
        lo = self._support_bound(floor_e, n_sigma)
        if lo is None:
            return self._support_exact(r, floor_e, n_sigma)
        cand = np.flatnonzero(r >= np.float32(lo * (1 - 1e-4)))
        return cand[self._reaches(r[cand], floor_e, n_sigma)]

    def dark_radiance(self, floor: float | None, n_sigma: float = 4.0) -> float:
        """Radiance (render units) under which support(., floor) never takes a pixel,
        a little below the exact bound; 0 when every pixel is simulated (no floor, a
        noise-free model, or one where even a dark pixel can reach the floor).
        The renderer need not resolve pixels below it (blender/job.py dark_radiance)."""
        if floor is None or not self.noise:
            return 0.0
        lo = self._support_bound(floor * self.max_dn / self.dn_per_e, n_sigma)
        return 0.0 if lo is None else float(lo * (1 - 1e-4))

    def _support_bound(self, floor_e: float, n_sigma: float) -> float | None:
        """The lower end of the bisection bracket of the smallest radiance that passes
        _reaches (float64), None when no bound is used (every pixel gets the full test).
        It depends only on the model and (floor_e, n_sigma), so it is kept per model
        state: the 60 bisection steps cost ~3 ms, more than the pixel test of an image."""
        key = (tuple(getattr(self, f.name) for f in fields(self)), float(floor_e), float(n_sigma))
        if key in _BOUNDS:
            return _BOUNDS[key]
        lo, hi = 0.0, max(floor_e, 1.0) / self.electrons_per_unit + 1.0
        if self._reaches(np.array([0.0]), floor_e, n_sigma)[0]:
            lo = None  # even a dark pixel can: (nearly) all
        elif not self._reaches(np.array([hi]), floor_e, n_sigma)[0]:
            lo = None  # bound not found (unusual model): full test
        else:
            for _ in range(60):  # bisection: smallest radiance that passes (float64)
                mid = 0.5 * (lo + hi)
                if self._reaches(np.array([mid]), floor_e, n_sigma)[0]:
                    hi = mid
                else:
                    lo = mid
        if len(_BOUNDS) > 256:
            _BOUNDS.clear()
        _BOUNDS[key] = lo
        return lo

    def _reaches(self, r: np.ndarray, floor_e: float, n_sigma: float) -> np.ndarray:
        mu = np.minimum(self.mean_electrons(r), self.full_well_e)
        return mu + n_sigma * np.sqrt(mu + self.read_noise_e**2) + 0.5 / self.dn_per_e >= floor_e

    def _support_exact(self, r: np.ndarray, floor_e: float, n_sigma: float) -> np.ndarray:
        return np.flatnonzero(self._reaches(r, floor_e, n_sigma))

    def simulated_pixels(self, radiance: np.ndarray, floor: float | None) -> np.ndarray | None:
        """Flat indices of the pixels iter_frames(radiance, floor=floor) can make
        non-zero (the rest stay 0 in every frame); None: any pixel can."""
        if floor is None or not self.noise:
            return None
        return self.support(np.asarray(radiance, dtype=np.float32), floor)

    def iter_frames(
        self,
        radiance: np.ndarray,
        rng: np.random.Generator,
        n_frames: int | None = None,
        floor: float | None = None,
        chunk: int = 16,
        pixels: np.ndarray | None = None,
    ) -> Iterator[np.ndarray]:
        """Yield `n_frames` (default self.frames) noisy frames (H, W) float32.

        With `floor` (fraction of full scale, e.g. the blob threshold), only the
        pixels that can reach the floor are simulated (see `support`); the rest
        are 0. Blob detection on such frames is identical to dense frames for any
        threshold >= floor (to n_sigma = 4, see `support`), and it is much faster.
        `pixels`: simulated_pixels(radiance, floor) when the caller has it already.
        The yielded array is reused between frames: copy it to keep it.
        """
        radiance = np.asarray(radiance, dtype=np.float32)
        if radiance.ndim != 2:
            raise ValueError(f"radiance must be (H, W), got shape {radiance.shape}")
        n = self.frames if n_frames is None else int(n_frames)
        if not self.noise:
            clean = self.expected(radiance)
            for _ in range(n):
                yield clean
            return
        if floor is None:
            lam = self.mean_electrons(radiance)
            for _ in range(n):
                yield self._digitise(lam, rng)
            return
        idx = self.support(radiance, floor) if pixels is None else pixels
        lam = self.mean_electrons(radiance.ravel()[idx])  # elementwise: the simulated pixels only
        out = np.zeros(radiance.shape, np.float32)
        flat = out.reshape(-1)
        done = 0
        while done < n:
            k = min(chunk, n - done)
            vals = self._digitise(np.broadcast_to(lam, (k, lam.size)), rng)
            for i in range(k):
                flat[idx] = vals[i]
                yield out
            done += k

    def frame_chunks(
        self,
        radiance: np.ndarray,
        rng: np.random.Generator,
        n_frames: int | None = None,
        floor: float | None = None,
        pixels: np.ndarray | None = None,
        chunk: int = 16,
    ) -> Iterator[list[np.ndarray]]:
        """The frames of iter_frames (same draws, same order) in lists of up to
        ``chunk`` distinct arrays, for batch consumers (blobs.detect_blobs_many);
        the arrays are reused from one list to the next: copy them to keep them."""
        radiance = np.asarray(radiance, dtype=np.float32)
        if floor is None or not self.noise or radiance.ndim != 2:
            batch: list[np.ndarray] = []
            for f in self.iter_frames(radiance, rng, n_frames, floor, chunk, pixels):
                batch.append(f.copy())
                if len(batch) == chunk:
                    yield batch
                    batch = []
            if batch:
                yield batch
            return
        n = self.frames if n_frames is None else int(n_frames)
        idx = self.support(radiance, floor) if pixels is None else pixels
        lam = self.mean_electrons(radiance.ravel()[idx])  # elementwise: the simulated pixels only
        bufs = [np.zeros(radiance.shape, np.float32) for _ in range(min(chunk, n))]
        done = 0
        while done < n:
            k = min(chunk, n - done)
            vals = self._digitise(np.broadcast_to(lam, (k, lam.size)), rng)
            for i in range(k):
                bufs[i].reshape(-1)[idx] = vals[i]
            yield bufs[:k]
            done += k

    def simulate(
        self,
        radiance: np.ndarray,
        rng: np.random.Generator,
        n_frames: int | None = None,
        floor: float | None = None,
    ) -> np.ndarray:
        """All frames at once, (N, H, W) float32 (memory: N*H*W*4 bytes); the same
        frames, in the same random stream, as iter_frames (the sparse case fills
        the simulated pixels of one zeroed array instead of copying full frames)."""
        radiance = np.asarray(radiance, dtype=np.float32)
        n = self.frames if n_frames is None else int(n_frames)
        if floor is None or not self.noise or radiance.ndim != 2:
            return np.stack([f.copy() for f in self.iter_frames(radiance, rng, n, floor)])
        idx = self.support(radiance, floor)
        lam = self.mean_electrons(radiance.ravel()[idx])  # elementwise: the simulated pixels only
        out = np.zeros((n, radiance.size), np.float32)
        for done in range(0, n, 16):  # the chunks of iter_frames: same draws
            k = min(16, n - done)
            out[done : done + k, idx] = self._digitise(np.broadcast_to(lam, (k, lam.size)), rng)
        return out.reshape(n, *radiance.shape)
