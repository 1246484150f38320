"""biequi: bi-equivariant global point-cloud registration (BiEquiFormer) on the CPU.

One obvious call::

    import biequi
    reg = biequi.Registrar()                 # the embedded model; or Registrar("model.safetensors")
    result = reg.register(reference, source) # (N, 3) float32/float64 arrays
    result.transform                         # (4, 4) float64 T_ref_src: x_ref ≈ R @ x_src + t
    results = reg.register_many(pairs)       # many pairs, in order: local threads or a Dask cluster

The answer moves exactly with the inputs: rotating or translating either cloud changes the transform by
the same motion (bi-equivariance), so no initial guess is needed.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _biequi
from .errors import BiequiError, InputError, InputTypeError, PointCloudFileError, RegistrationError, WeightsError

__version__: str = _biequi.__version__

VERIFY_HYPOTHESES: int = _biequi.VERIFY_HYPOTHESES
"""Default of ``Registrar(verify_hypotheses=)``: the engine's ``biequi_core::VERIFY_HYPOTHESES``."""
REFINE_ITERATIONS: int = _biequi.REFINE_ITERATIONS
"""Default of ``Registrar(refine_iterations=)``: the engine's ``biequi_core::REFINE_ITERATIONS``."""
TRAINING_POINT_LIMIT: int = _biequi.TRAINING_POINT_LIMIT
"""Default of ``Registrar(max_points=)``: the per-cloud cap the embedded model was trained with."""
SECOND_LOOK_BELOW: float = _biequi.SECOND_LOOK_BELOW
"""Default of ``Registrar(second_look=)``: the engine's ``biequi_core::SECOND_LOOK_BELOW``."""
LOCAL_WORKERS: int = 2
"""Default of ``register_many(workers=)`` without a Dask client: pairs in flight at once on local threads.
They share the registrar's thread pool, so a second pair only fills the gaps the first leaves (reading
files, the engine's serial stretches); more add nothing on top."""
PreparedCloud = _biequi.PreparedCloud

__all__ = [
    "Registrar",
    "PreparedCloud",
    "RegistrationResult",
    "read_point_cloud",
    "register",
    "register_many",
    "embedded_weights",
    "VERIFY_HYPOTHESES",
    "REFINE_ITERATIONS",
    "TRAINING_POINT_LIMIT",
    "SECOND_LOOK_BELOW",
    "LOCAL_WORKERS",
    "BiequiError",
    "InputError",
    "InputTypeError",
    "WeightsError",
    "PointCloudFileError",
    "RegistrationError",
]

PathLike = Union[str, "os.PathLike[str]"]
Cloud = Union[np.ndarray, PathLike]
"""A point cloud for :func:`register_many`: an (N, 3) array, or the path of a file that
:func:`read_point_cloud` reads."""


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
    voxel_size: float
    """The voxel size the clouds were registered at, in your units: ``voxel_size=`` or its estimate."""
    timings: Dict[str, float] = field(default_factory=dict)
    """Seconds per stage (``backbone``, ``transformer``, ..., ``total``)."""
    confidence: Optional[float] = None
    """Probability that ``transform`` meets the 3DMatch criterion (RMSE < 0.2 m at model scale), from
    the weight file's calibrated confidence model; None when the file has none."""
    verdict: Optional[str] = None
    """``"registered"``, ``"uncertain"`` or ``"no_overlap"`` at the default thresholds; None without a
    confidence."""
    looks: int = 1
    """How many registrations the answer was chosen from: 2 when the first one's confidence was below
    ``second_look``."""
    max_points: int = 0
    """The thinning cap the answer was registered at: ``max_points``, or the second look's."""
    signals: Dict[str, float] = field(default_factory=dict)
    """What the engine measured of its answer (pose-invariant): inlier ratio, overlap, runner-up margins..."""

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation block of :attr:`transform`."""
        return self.transform[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """(3,) translation of :attr:`transform`."""
        return self.transform[:3, 3]


def _points(obj: Any, name: str) -> np.ndarray:
    """``obj`` as an (N, 3) array the engine reads in place: C-contiguous, aligned, native-endian float64
    (or float32, which the engine widens). Integers and float16 become float64; other layouts are
    copied. ``name`` says which input an error is about."""
    if obj is None or isinstance(obj, (str, bytes, os.PathLike)):
        hint = " (read files with biequi.read_point_cloud; register_many takes paths)" if obj is not None else ""
        raise InputTypeError(f"{name} must be an (N, 3) array of coordinates, got {type(obj).__name__}{hint}")
    try:
        a = obj if isinstance(obj, np.ndarray) else np.asarray(obj)
    except (TypeError, ValueError) as e:  # ragged nested lists, objects numpy cannot read
        raise InputError(f"{name} must be an (N, 3) array of coordinates, got {type(obj).__name__}: {e}") from None
    got = f"shape {a.shape} dtype {a.dtype}"
    if a.dtype.kind not in "fiu":
        raise InputTypeError(f"{name} must hold real numbers (float or integer), got {got}")
    if a.ndim != 2 or a.shape[1] != 3:
        hint = ""
        if a.ndim == 2 and a.shape[0] == 3:
            hint = f"; it looks transposed: pass {name}.T"
        elif a.ndim == 2 and a.shape[1] > 3:
            hint = f"; if the first three columns are x, y, z, pass {name}[:, :3]"
        raise InputError(f"{name} must be an (N, 3) array of coordinates, got {got}{hint}")
    want = np.float32 if a.dtype.kind == "f" and a.dtype.itemsize == 4 else np.float64
    try:
        return np.require(a, dtype=want, requirements=["C_CONTIGUOUS", "ALIGNED"])
    except MemoryError:
        raise MemoryError(f"{name}: no memory for a contiguous {np.dtype(want)} copy of the {got} array") from None


def _cloud(obj: Any, name: str) -> Any:
    """A cloud from :meth:`Registrar.prepare` as it is, anything else through :func:`_points`."""
    return obj if isinstance(obj, PreparedCloud) else _points(obj, name)


class Registrar:
    """A loaded model. Create once, call :meth:`register` many times (thread-safe; the GIL is released
    while it works, and it stays usable in processes forked from this one). It pickles, carrying its
    weight bytes (or only the name of the embedded model) and its options, so it can be sent to other
    processes and machines (:meth:`register_many` sends it once to each Dask worker).

    Args:
        weights: a ``.safetensors`` path, its bytes, or ``None`` for the model embedded in the wheel.
        voxel_size: voxel size of your data in its units. ``None``: estimated per pair from the clouds'
            extent (indoor scans in metres get the model's own, 0.025). Every length parameter scales
            with it (object scans ~0.00125, outdoor LiDAR ~0.1); the transform is returned in your units.
        threads: worker threads (default: all cores). Results do not depend on it.
        max_points: thin each cloud to at most this many points, as the training data were (``0``: use
            every point; ``None``: ``TRAINING_POINT_LIMIT`` = 6000, the training cap of the embedded model).
        refine_iterations: iterations of the final ICP refinement (``0``: the model's transform as it is,
            no verification either; ``None``: ``REFINE_ITERATIONS`` = 30).
        verify_hypotheses: how many of the model's best hypotheses to verify, after a short ICP each, by
            how well the model's features agree where they overlap, how many of its matches each
            explains and how firmly those pin the pose down, before the final ICP (``0`` or ``1``: the
            model's winner; ``None``: ``VERIFY_HYPOTHESES`` = 16).
        second_look: below this confidence, register the pair again with the clouds thinned to 1.5×
            ``max_points`` and keep that answer if it is more confident by more than 0.01 (``0``: never; ``None``:
            ``SECOND_LOOK_BELOW`` = 0.3). Needs the weight file's confidence model.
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
        second_look: Optional[float] = None,
        num_correspondences: Optional[int] = None,
        sinkhorn_iterations: Optional[int] = None,
        acceptance_radius: Optional[float] = None,
    ) -> None:
        if isinstance(weights, (bytearray, memoryview)):
            weights = bytes(weights)
        elif weights is not None and not isinstance(weights, bytes):
            weights = os.fspath(weights)
        options = dict(
            voxel_size=voxel_size,
            threads=threads,
            max_points=max_points,
            refine_iterations=refine_iterations,
            verify_hypotheses=verify_hypotheses,
            second_look=second_look,
            num_correspondences=num_correspondences,
            sinkhorn_iterations=sinkhorn_iterations,
            acceptance_radius=acceptance_radius,
        )
        self._native = _biequi.Registrar(weights, **options)
        # Kept for pickling; threads=None stays None so that a copy on another machine uses its cores.
        self._options = {k: v for k, v in options.items() if v is not None}
        self._embedded = _biequi.embedded_weights() if weights is None else None

    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...]]:
        return (_unpickle_registrar, (self._native.weight_bytes, self._embedded, self._options))

    def register(self, reference: Any, source: Any) -> RegistrationResult:
        """Estimate ``T_ref_src`` aligning ``source`` onto ``reference``, both (N, 3) arrays of
        coordinates (any N ≥ a few hundred; they need not overlap fully) or clouds from :meth:`prepare`
        (the result is bitwise the same). C-contiguous float64 arrays are read in place; float32 is
        widened, integers and float16 become float64, and any other layout (strided, Fortran order,
        big-endian, unaligned) is copied first.

        Raises:
            InputError: wrong shape (the message says what it got), NaN/inf, empty or degenerate clouds.
            InputTypeError: not an array of real numbers (a ``TypeError`` too).
            RegistrationError: too few correspondences to estimate a transform.
            MemoryError: a layout that needs a copy does not fit in memory.
        """
        d = self._native.register(_cloud(reference, "reference"), _cloud(source, "source"))
        return RegistrationResult(**d)

    def register_many(
        self,
        pairs: Iterable[Tuple[Cloud, Cloud]],
        client: Any = None,
        *,
        workers: Optional[int] = None,
        return_exceptions: bool = False,
    ) -> List[Union[RegistrationResult, BaseException]]:
        """Register each ``(reference, source)`` pair; results come back in the order of ``pairs``.

        Args:
            pairs: ``(reference, source)`` pairs, each cloud an (N, 3) array or a point-cloud file path.
                Paths are read where the pair runs (on a Dask worker: that worker's file system).
            client: a ``dask.distributed.Client`` (``pip install biequi[dask]``): the pairs run as tasks on
                its workers, and this registrar travels once to each worker. On a worker it uses
                ``threads`` threads, by default all of that machine's cores: with several worker processes
                per machine, give ``Registrar(threads=cores // processes)``. ``None``: threads of this
                process, sharing this registrar.
            workers: without a client, pairs in flight at once (default :data:`LOCAL_WORKERS`).
            return_exceptions: put a failed pair's exception in its place instead of raising it.

        Raises:
            InputError, InputTypeError: a pair or an array is malformed (before any pair runs).
            The first failed pair's exception, its message prefixed with ``pairs[i]``, unless
            ``return_exceptions``.
        """
        items = [_pair(i, p) for i, p in enumerate(pairs)]
        if client is None:
            return _register_local(self, items, LOCAL_WORKERS if workers is None else workers, return_exceptions)
        if workers is not None:
            raise InputError("workers= is for local threads; a Dask client runs pairs on its own workers")
        return _register_on_dask(self, items, client, return_exceptions)

    def prepare(self, points: Any, role: str = "reference") -> PreparedCloud:
        """Run every stage that depends on ``points`` alone (thinning, pyramid, features, geometric
        embedding, normals) once, for many :meth:`register` calls: a map registered against many scans,
        say. ``role`` (``"reference"`` or ``"source"``) only names the cloud in errors. Only this registrar
        can use it. With ``voxel_size=None`` the cloud is prepared at its own estimate
        (``PreparedCloud.voxel_size``), which the pairs it joins then use. The embedding it keeps takes about
        9 MB for a 3DMatch fragment, 460 MB for a whole 3M-point room.

        Raises:
            InputError: as :meth:`register` for a bad cloud.
        """
        return self._native.prepare(_points(points, "points"), role)

    @property
    def config(self) -> Dict[str, Any]:
        """The model's hyper-parameters (from the weight file)."""
        return json.loads(self._native.config_json())

    @property
    def threads(self) -> int:
        return int(self._native.threads)

    @property
    def voxel_size(self) -> Optional[float]:
        """The input voxel size given; ``None``: auto, each registration estimates it
        (:attr:`RegistrationResult.voxel_size` says which it used)."""
        return self._native.voxel_size

    def __repr__(self) -> str:
        return f"biequi.Registrar(weights={self._native.weights!r}, voxel_size={self.voxel_size}, threads={self.threads})"


def _unpickle_registrar(weight_bytes: Optional[bytes], embedded: Optional[str], options: Dict[str, Any]) -> Registrar:
    if weight_bytes is None and embedded != _biequi.embedded_weights():
        raise WeightsError(
            f"this Registrar was pickled with the embedded model {embedded!r}, but the biequi here embeds "
            f"{_biequi.embedded_weights()!r}: install the same wheel, or pickle a Registrar(weights=PATH)"
        )
    return Registrar(weight_bytes, **options)


def _pair(i: int, pair: Any) -> Tuple[Cloud, Cloud]:
    """Check one ``register_many`` pair before anything runs: paths stay paths, arrays become what the
    engine reads."""
    if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
        raise InputTypeError(f"pairs[{i}] must be a (reference, source) pair, got {type(pair).__name__}")
    return tuple(  # type: ignore[return-value]
        os.fspath(c) if isinstance(c, (str, os.PathLike)) else _points(c, f"pairs[{i}] {name}")
        for c, name in zip(pair, ("reference", "source"))
    )


def _register_pair(registrar: Registrar, i: int, reference: Cloud, source: Cloud) -> RegistrationResult:
    """One ``register_many`` pair, where it runs (a local thread or a Dask worker)."""
    try:
        clouds = [read_point_cloud(c) if isinstance(c, str) else c for c in (reference, source)]
        return registrar.register(*clouds)
    except (BiequiError, OSError) as e:
        raise type(e)(f"pairs[{i}]: {e}") from e


def _register_local(
    registrar: Registrar, items: List[Tuple[Cloud, Cloud]], workers: int, return_exceptions: bool
) -> List[Union[RegistrationResult, BaseException]]:
    if workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    out: List[Union[RegistrationResult, BaseException]] = []
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="biequi-pair") as pool:
        futures = [pool.submit(_register_pair, registrar, i, r, s) for i, (r, s) in enumerate(items)]
        for f in futures:
            e = f.exception()
            if e is not None and not return_exceptions:
                pool.shutdown(cancel_futures=True)
                raise e
            out.append(e if e is not None else f.result())
    return out


def _register_on_dask(
    registrar: Registrar, items: List[Tuple[Cloud, Cloud]], client: Any, return_exceptions: bool
) -> List[Union[RegistrationResult, BaseException]]:
    # Scattered once with broadcast: each worker unpickles the registrar (and its weights) once and
    # every task on it shares that copy.
    remote = client.scatter(registrar, broadcast=True, hash=False)
    futures = [client.submit(_register_pair, remote, i, r, s, pure=False) for i, (r, s) in enumerate(items)]
    out: List[Union[RegistrationResult, BaseException]] = []
    try:
        for f in futures:
            try:
                out.append(f.result())
            except Exception as e:
                if not return_exceptions:
                    raise
                out.append(e)
    finally:
        client.cancel(futures + [remote])
    return out


def register(reference: Any, source: Any, weights: Union[PathLike, bytes, None] = None, **options: Any) -> RegistrationResult:
    """One-shot :meth:`Registrar.register` (loads the model each call; keep a :class:`Registrar` for
    repeated use). ``options`` are :class:`Registrar`'s keyword arguments."""
    return Registrar(weights, **options).register(reference, source)


def register_many(
    pairs: Iterable[Tuple[Cloud, Cloud]],
    client: Any = None,
    *,
    weights: Union[PathLike, bytes, None] = None,
    workers: Optional[int] = None,
    return_exceptions: bool = False,
    **options: Any,
) -> List[Union[RegistrationResult, BaseException]]:
    """:meth:`Registrar.register_many` with a new :class:`Registrar` (``weights``, ``options``)."""
    return Registrar(weights, **options).register_many(
        pairs, client, workers=workers, return_exceptions=return_exceptions
    )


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
