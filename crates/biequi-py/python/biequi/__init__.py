"""biequi: bi-equivariant global point-cloud registration (BiEquiFormer) on the CPU.

One obvious call::

    import biequi
    reg = biequi.Registrar()                 # the embedded model; or Registrar("model.safetensors")
    result = reg.register(reference, source) # (N, 3) float32/float64 arrays
    result.transform                         # (4, 4) float64 T_ref_src: x_ref ≈ R @ x_src + t

The answer moves exactly with the inputs: rotating or translating either cloud changes the transform by
the same motion (bi-equivariance), so no initial guess is needed.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from . import _biequi
from .errors import BiequiError, InputError, PointCloudFileError, RegistrationError, WeightsError

__version__: str = _biequi.__version__

__all__ = [
    "Registrar",
    "RegistrationResult",
    "read_point_cloud",
    "register",
    "embedded_weights",
    "BiequiError",
    "InputError",
    "WeightsError",
    "PointCloudFileError",
    "RegistrationError",
]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class RegistrationResult:
    """The result of :meth:`Registrar.register`. Frames are named: ``transform`` maps source
    coordinates into the reference frame."""

    transform: np.ndarray
    """(4, 4) float64 ``T_ref_src``: ``x_ref ≈ transform[:3, :3] @ x_src + transform[:3, 3]``."""
    correspondences: np.ndarray
    """(K, 2) int64: row ``k`` is ``(reference index, source index)`` into the inputs."""
    scores: np.ndarray
    """(K,) float32 fine matching scores in (0, 1]."""
    inliers: np.ndarray
    """(K,) bool: correspondence ``k`` agrees with ``transform`` within the acceptance radius."""
    inlier_count: int
    inlier_ratio: float
    """``inlier_count / K``."""
    num_superpoints: Tuple[int, int]
    """Superpoints of the reference and the source."""
    timings: Dict[str, float] = field(default_factory=dict)
    """Seconds per stage (``backbone``, ``transformer``, ..., ``total``)."""

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation block of :attr:`transform`."""
        return self.transform[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """(3,) translation of :attr:`transform`."""
        return self.transform[:3, 3]


def _array(a: Any) -> Any:
    # ndarrays go to Rust as they are (borrowed without copying when C-contiguous float64, and
    # checked there so errors name the shape and dtype); lists and the like become float64 arrays.
    if isinstance(a, np.ndarray):
        return a
    try:
        return np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        return a


class Registrar:
    """A loaded model. Create once, call :meth:`register` many times (thread-safe; the GIL is released
    while it works, and it stays usable in processes forked from this one).

    Args:
        weights: a ``.safetensors`` path, its bytes, or ``None`` for the model embedded in the wheel.
        voxel_size: voxel size of your data in its units. ``None``: estimated per pair from the clouds'
            extent (indoor scans in metres get the model's own, 0.025). Every length parameter scales
            with it (object scans ~0.00125, outdoor LiDAR ~0.1); the transform is returned in your units.
        threads: worker threads (default: all cores). Results do not depend on it.
        max_points: thin each cloud to at most this many points, as the training data were (``0``: use
            every point; ``None``: 6000, the training cap of the embedded model).
        refine_iterations: iterations of the final ICP refinement (``0``: the model's transform as it is,
            no verification either; ``None``: 30).
        verify_hypotheses: how many of the model's best hypotheses to verify, after a short ICP each, by
            how well the model's features agree where they overlap, before the final ICP (``0`` or ``1``:
            the model's winner; ``None``: 16).
        num_correspondences, sinkhorn_iterations, acceptance_radius: override the model's values
            (``acceptance_radius`` in your units).

    Raises:
        WeightsError: the weights are not a valid biequi model.
        FileNotFoundError: ``weights`` names a missing file.
        InputError: an option is out of range.
    """

    def __init__(
        self,
        weights: Union[PathLike, bytes, None] = None,
        *,
        voxel_size: Optional[float] = None,
        threads: Optional[int] = None,
        max_points: Optional[int] = None,
        refine_iterations: Optional[int] = None,
        verify_hypotheses: Optional[int] = None,
        num_correspondences: Optional[int] = None,
        sinkhorn_iterations: Optional[int] = None,
        acceptance_radius: Optional[float] = None,
    ) -> None:
        if isinstance(weights, (bytearray, memoryview)):
            weights = bytes(weights)
        elif weights is not None and not isinstance(weights, bytes):
            weights = os.fspath(weights)
        self._native = _biequi.Registrar(
            weights,
            voxel_size=voxel_size,
            threads=threads,
            max_points=max_points,
            refine_iterations=refine_iterations,
            verify_hypotheses=verify_hypotheses,
            num_correspondences=num_correspondences,
            sinkhorn_iterations=sinkhorn_iterations,
            acceptance_radius=acceptance_radius,
        )

    def register(self, reference: Any, source: Any) -> RegistrationResult:
        """Estimate ``T_ref_src`` aligning ``source`` onto ``reference``, both (N, 3) float32 or
        float64 arrays (any N ≥ a few hundred; they need not overlap fully).

        Raises:
            InputError: wrong shape or dtype (the message says what it got), NaN/inf, empty or
                degenerate clouds.
            RegistrationError: too few correspondences to estimate a transform.
        """
        d = self._native.register(_array(reference), _array(source))
        return RegistrationResult(**d)

    @property
    def config(self) -> Dict[str, Any]:
        """The model's hyper-parameters (from the weight file)."""
        return json.loads(self._native.config_json())

    @property
    def threads(self) -> int:
        return int(self._native.threads)

    @property
    def voxel_size(self) -> float:
        """The input voxel size given, or the model's own when ``voxel_size=None`` (auto: each
        registration estimates it from its pair, the model's own for indoor scans in metres)."""
        v = self._native.voxel_size
        return float(self.config["voxel_size"] if v is None else v)

    def __repr__(self) -> str:
        return f"biequi.Registrar(weights={self._native.weights!r}, voxel_size={self.voxel_size}, threads={self.threads})"


def register(reference: Any, source: Any, weights: Union[PathLike, bytes, None] = None, **options: Any) -> RegistrationResult:
    """One-shot :meth:`Registrar.register` (loads the model each call; keep a :class:`Registrar` for
    repeated use). ``options`` are :class:`Registrar`'s keyword arguments."""
    return Registrar(weights, **options).register(reference, source)


def read_point_cloud(path: PathLike) -> np.ndarray:
    """Read an (N, 3) float64 array of positions from ``.ply`` (ascii, binary little/big endian),
    ``.pcd`` (ascii, binary), ``.xyz``/``.txt``/``.csv`` or ``.npy``. Values are returned as stored
    (non-finite ones included).

    Raises:
        FileNotFoundError, OSError: the file cannot be read.
        PointCloudFileError: malformed, truncated or unsupported (the message names file and problem).
    """
    return _biequi.read_point_cloud(os.fspath(path))


def embedded_weights() -> Optional[str]:
    """The file name of the model embedded in this build, or ``None``."""
    return _biequi.embedded_weights()
