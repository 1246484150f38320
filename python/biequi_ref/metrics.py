"""Registration metrics (seed paper §A.4; GeoTransformer's evaluation)."""
from __future__ import annotations

import numpy as np


def project_so3(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_error_deg(r_est: np.ndarray, r_gt: np.ndarray) -> float:
    c = np.clip((np.trace(r_est.T @ project_so3(r_gt)) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def registration_errors(t_est: np.ndarray, t_gt: np.ndarray, src_points: np.ndarray) -> dict:
    """RMSE of the source points under T_gt⁻¹·T_est, RRE (degrees) and RTE (metres)."""
    delta = np.linalg.inv(t_gt) @ t_est
    moved = src_points @ delta[:3, :3].T + delta[:3, 3]
    rmse = float(np.sqrt(np.mean(np.sum((moved - src_points) ** 2, axis=1))))
    return {"rmse": rmse, "rre_deg": rotation_error_deg(t_est[:3, :3], t_gt[:3, :3]),
            "rte_m": float(np.linalg.norm(t_est[:3, 3] - t_gt[:3, 3]))}
