//! Point inputs in the caller's own types and results as nalgebra types.
//!
//! [`Registrar::register`](crate::Registrar::register) takes any [`PointCloud`]: a slice, `Vec` or array
//! of `[f64; 3]`, `[f32; 3]`, `nalgebra::Point3<f64>` or `nalgebra::Point3<f32>`. float64 storage is
//! borrowed as it is (no copy); float32 is widened once (exactly: every f32 is an f64).
//!
//! ```
//! use biequi_core::nalgebra::Point3;
//! use biequi_core::PointCloud;
//! let p = vec![Point3::new(1.0f32, 2.0, 3.0)];
//! assert_eq!(p.points_f64()[0], [1.0, 2.0, 3.0]);
//! ```

use std::borrow::Cow;

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion};

use crate::geometry::Point;
use crate::Registration;

/// One point type that registration accepts.
pub trait PointCoords: Sized {
    /// The points as float64 `[x, y, z]`, borrowed where the storage already is that.
    fn slice_as_f64(points: &[Self]) -> Cow<'_, [Point]>;
}

impl PointCoords for [f64; 3] {
    fn slice_as_f64(points: &[Self]) -> Cow<'_, [Point]> {
        Cow::Borrowed(points)
    }
}

impl PointCoords for [f32; 3] {
    fn slice_as_f64(points: &[Self]) -> Cow<'_, [Point]> {
        Cow::Owned(points.iter().map(|p| p.map(f64::from)).collect())
    }
}

impl PointCoords for Point3<f64> {
    fn slice_as_f64(points: &[Self]) -> Cow<'_, [Point]> {
        // Point3<f64> is three contiguous f64 (nalgebra implements bytemuck::Pod for it): a view.
        Cow::Borrowed(bytemuck::cast_slice(points))
    }
}

impl PointCoords for Point3<f32> {
    fn slice_as_f64(points: &[Self]) -> Cow<'_, [Point]> {
        Cow::Owned(points.iter().map(|p| p.coords.map(f64::from).into()).collect())
    }
}

/// A point cloud that registration accepts (see the module docs).
pub trait PointCloud {
    /// The points as float64 `[x, y, z]`, borrowed where the storage already is that.
    fn points_f64(&self) -> Cow<'_, [Point]>;
}

impl<P: PointCoords> PointCloud for [P] {
    fn points_f64(&self) -> Cow<'_, [Point]> {
        P::slice_as_f64(self)
    }
}

impl<P: PointCoords> PointCloud for Vec<P> {
    fn points_f64(&self) -> Cow<'_, [Point]> {
        P::slice_as_f64(self)
    }
}

impl<P: PointCoords, const N: usize> PointCloud for [P; N] {
    fn points_f64(&self) -> Cow<'_, [Point]> {
        P::slice_as_f64(self)
    }
}

impl Registration {
    /// `T_ref_src` as a nalgebra isometry (`x_ref = iso * y_src`). The rotation becomes a unit quaternion,
    /// which rounds at the 1e-16 level; [`Registration::t_ref_src`] holds the matrix as estimated.
    pub fn isometry(&self) -> Isometry3<f64> {
        let rigid = self.rigid();
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rigid.r));
        Isometry3::from_parts(Translation3::from(rigid.t), rotation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float64_inputs_are_borrowed_and_float32_widened_exactly() {
        let a = vec![[1.0f64, 2.0, 3.0], [4.0, 5.0, 6.0]];
        assert!(matches!(a.points_f64(), Cow::Borrowed(s) if std::ptr::eq(s.as_ptr(), a.as_ptr())));
        let p: Vec<Point3<f64>> = a.iter().map(|q| Point3::from(*q)).collect();
        let view = p.points_f64();
        assert!(matches!(view, Cow::Borrowed(_)));
        assert_eq!(&*view, &a[..]);
        let f = [[0.1f32, -2.5, 1e-7]; 2];
        let w = f.points_f64();
        assert_eq!(w[1], [f64::from(0.1f32), -2.5, f64::from(1e-7f32)]);
        let q: Vec<Point3<f32>> = f.iter().map(|q| Point3::from(*q)).collect();
        assert_eq!(q[..].points_f64(), w);
    }
}
