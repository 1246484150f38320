# Stubs of the native module (crates/biequi-py/src/lib.rs). Use the facade in biequi/__init__.py.
from typing import Any, Dict, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str
VERIFY_HYPOTHESES: int
REFINE_ITERATIONS: int
TRAINING_POINT_LIMIT: int
SECOND_LOOK_BELOW: float

class Registrar:
    def __init__(
        self,
        weights: Union[str, bytes, None] = None,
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
    ) -> None: ...
    def register(
        self, reference: Union[npt.ArrayLike, PreparedCloud], source: Union[npt.ArrayLike, PreparedCloud]
    ) -> Dict[str, Any]: ...
    def prepare(self, points: npt.ArrayLike, role: str = "reference") -> PreparedCloud: ...
    def config_json(self) -> str: ...
    @property
    def threads(self) -> int: ...
    @property
    def weights(self) -> str: ...
    @property
    def weight_bytes(self) -> Optional[bytes]: ...
    @property
    def voxel_size(self) -> Optional[float]: ...

class PreparedCloud:
    @property
    def num_points(self) -> int: ...
    @property
    def voxel_size(self) -> float: ...
    @property
    def seconds(self) -> float: ...

def read_point_cloud(path: str) -> npt.NDArray[np.float64]: ...
def embedded_weights() -> Optional[str]: ...
