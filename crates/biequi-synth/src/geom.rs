//! Analytic primitives with exact ray intersection: oriented boxes, vertical cylinders and spheres.
//!
//! Units are metres. The world frame has z up; the floor of the scene is z = 0.

use nalgebra::{Matrix3, Vector3};

pub type V3 = Vector3<f64>;

/// A ray `o + t·d`, with `d` of unit length.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: V3,
    pub d: V3,
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub fn empty() -> Self {
        Self {
            min: V3::repeat(f64::INFINITY),
            max: V3::repeat(f64::NEG_INFINITY),
        }
    }
    pub fn grow(&mut self, b: &Aabb) {
        self.min = self.min.inf(&b.min);
        self.max = self.max.sup(&b.max);
    }
    pub fn centre(&self) -> V3 {
        (self.min + self.max) * 0.5
    }
    /// Slab test; returns the entry distance if the ray meets the box within (0, t_max).
    #[inline]
    pub fn hit(&self, o: &V3, inv_d: &V3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (self.min[a] - o[a]) * inv_d[a];
            let tb = (self.max[a] - o[a]) * inv_d[a];
            let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
            // NaN (0 * inf) compares false and leaves the bound unchanged, which is the right outcome.
            if lo > t0 {
                t0 = lo;
            }
            if hi < t1 {
                t1 = hi;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

/// The shape of a primitive.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// Box with centre, rotation (columns = local axes in world) and half extents.
    Box {
        centre: V3,
        rot: Matrix3<f64>,
        half: V3,
    },
    /// Cylinder with a vertical axis: base centre (x, y, z0), radius and height.
    Cylinder {
        base: V3,
        radius: f64,
        height: f64,
    },
    Sphere {
        centre: V3,
        radius: f64,
    },
    /// Triangle with vertex `a` and edges `e1 = b − a`, `e2 = c − a` (two-sided).
    Triangle {
        a: V3,
        e1: V3,
        e2: V3,
    },
}

/// A primitive: shape plus the probability that the sensor gets no return from it (dark or shiny material).
#[derive(Clone, Debug, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub dropout: f32,
}

/// The nearest intersection of a ray with the scene.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    /// Unit normal facing against the ray.
    pub n: V3,
    pub prim: u32,
}

/// Rotation about the world z axis.
pub fn yaw(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl Primitive {
    /// Axis-aligned box from its corners.
    pub fn aabox(min: V3, max: V3) -> Self {
        Self::obox((min + max) * 0.5, (max - min) * 0.5, 0.0)
    }
    /// Box rotated by `yaw_angle` about z.
    pub fn obox(centre: V3, half: V3, yaw_angle: f64) -> Self {
        Primitive {
            shape: Shape::Box {
                centre,
                rot: yaw(yaw_angle),
                half,
            },
            dropout: 0.0,
        }
    }
    pub fn cylinder(base: V3, radius: f64, height: f64) -> Self {
        Primitive {
            shape: Shape::Cylinder { base, radius, height },
            dropout: 0.0,
        }
    }
    pub fn sphere(centre: V3, radius: f64) -> Self {
        Primitive {
            shape: Shape::Sphere { centre, radius },
            dropout: 0.0,
        }
    }
    pub fn triangle(a: V3, b: V3, c: V3) -> Self {
        Primitive {
            shape: Shape::Triangle {
                a,
                e1: b - a,
                e2: c - a,
            },
            dropout: 0.0,
        }
    }
    pub fn with_dropout(mut self, p: f32) -> Self {
        self.dropout = p;
        self
    }

    pub fn aabb(&self) -> Aabb {
        match &self.shape {
            Shape::Box { centre, rot, half } => {
                let ext = rot.abs() * half;
                Aabb {
                    min: centre - ext,
                    max: centre + ext,
                }
            }
            Shape::Cylinder { base, radius, height } => Aabb {
                min: V3::new(base.x - radius, base.y - radius, base.z),
                max: V3::new(base.x + radius, base.y + radius, base.z + height),
            },
            Shape::Sphere { centre, radius } => Aabb {
                min: centre - V3::repeat(*radius),
                max: centre + V3::repeat(*radius),
            },
            Shape::Triangle { a, e1, e2 } => {
                let (b, c) = (a + e1, a + e2);
                Aabb {
                    min: a.inf(&b).inf(&c),
                    max: a.sup(&b).sup(&c),
                }
            }
        }
    }

    /// Nearest intersection in (t_min, t_max), with the outward normal. Rays starting inside a solid
    /// report its exit surface, which the camera never needs (it stays in free space).
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        match &self.shape {
            Shape::Box { centre, rot, half } => {
                let o = rot.tr_mul(&(ray.o - centre));
                let d = rot.tr_mul(&ray.d);
                let mut t0 = t_min;
                let mut t1 = t_max;
                let mut axis = usize::MAX;
                let mut sign = 0.0;
                for a in 0..3 {
                    if d[a].abs() < 1e-12 {
                        if o[a].abs() > half[a] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[a];
                    let ta = (-half[a] - o[a]) * inv;
                    let tb = (half[a] - o[a]) * inv;
                    let (lo, hi, s) = if ta < tb { (ta, tb, -1.0) } else { (tb, ta, 1.0) };
                    if lo > t0 {
                        t0 = lo;
                        axis = a;
                        sign = s;
                    }
                    if hi < t1 {
                        t1 = hi;
                    }
                    if t0 > t1 {
                        return None;
                    }
                }
                if axis == usize::MAX {
                    return None; // origin inside the box
                }
                let mut nl = V3::zeros();
                nl[axis] = sign;
                Some((t0, rot * nl))
            }
            Shape::Cylinder { base, radius, height } => {
                let ox = ray.o.x - base.x;
                let oy = ray.o.y - base.y;
                let z0 = base.z;
                let z1 = base.z + height;
                let mut best: Option<(f64, V3)> = None;
                let a = ray.d.x * ray.d.x + ray.d.y * ray.d.y;
                if a > 1e-14 {
                    let b = ox * ray.d.x + oy * ray.d.y;
                    let c = ox * ox + oy * oy - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > t_min && t < t_max {
                            let z = ray.o.z + t * ray.d.z;
                            if z >= z0 && z <= z1 {
                                let n = V3::new(ox + t * ray.d.x, oy + t * ray.d.y, 0.0) / *radius;
                                best = Some((t, n));
                            }
                        }
                    }
                }
                if ray.d.z.abs() > 1e-12 {
                    for (zc, nz) in [(z0, -1.0), (z1, 1.0)] {
                        let t = (zc - ray.o.z) / ray.d.z;
                        if t > t_min && t < t_max && best.is_none_or(|(tb, _)| t < tb) {
                            let x = ox + t * ray.d.x;
                            let y = oy + t * ray.d.y;
                            if x * x + y * y <= radius * radius && ray.d.z * nz < 0.0 {
                                best = Some((t, V3::new(0.0, 0.0, nz)));
                            }
                        }
                    }
                }
                best
            }
            Shape::Triangle { a, e1, e2 } => {
                // Möller–Trumbore.
                let p = ray.d.cross(e2);
                let det = e1.dot(&p);
                if det.abs() < 1e-14 {
                    return None;
                }
                let inv = 1.0 / det;
                let s = ray.o - a;
                let u = s.dot(&p) * inv;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let q = s.cross(e1);
                let v = ray.d.dot(&q) * inv;
                if v < 0.0 || u + v > 1.0 {
                    return None;
                }
                let t = e2.dot(&q) * inv;
                if t > t_min && t < t_max {
                    let n = e1.cross(e2);
                    let len = n.norm();
                    if len == 0.0 {
                        return None;
                    }
                    Some((t, n / len))
                } else {
                    None
                }
            }
            Shape::Sphere { centre, radius } => {
                let oc = ray.o - centre;
                let b = oc.dot(&ray.d);
                let c = oc.norm_squared() - radius * radius;
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                if t > t_min && t < t_max {
                    Some((t, (oc + t * ray.d) / *radius))
                } else {
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            o: V3::from(o),
            d: V3::from(d).normalize(),
        }
    }

    #[test]
    fn box_hit_and_normal() {
        let b = Primitive::aabox(V3::new(1.0, -1.0, -1.0), V3::new(2.0, 1.0, 1.0));
        let (t, n) = b.intersect(&ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), 0.0, 10.0).unwrap();
        assert!((t - 1.0).abs() < 1e-12);
        assert_eq!(n, V3::new(-1.0, 0.0, 0.0));
        assert!(b
            .intersect(&ray([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), 0.0, 10.0)
            .is_none());
        // A rotated box: 45° about z, unit half extents, centred at x = 3; the nearest corner is at 3 − √2.
        let r = Primitive::obox(
            V3::new(3.0, 0.0, 0.0),
            V3::new(1.0, 1.0, 1.0),
            std::f64::consts::FRAC_PI_4,
        );
        let (t, _) = r.intersect(&ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), 0.0, 10.0).unwrap();
        assert!((t - (3.0 - 2f64.sqrt())).abs() < 1e-9);
        let bb = r.aabb();
        assert!((bb.min.x - (3.0 - 2f64.sqrt())).abs() < 1e-9);
    }

    #[test]
    fn cylinder_side_and_cap() {
        let c = Primitive::cylinder(V3::new(0.0, 0.0, 0.0), 0.5, 1.0);
        let (t, n) = c.intersect(&ray([-2.0, 0.0, 0.5], [1.0, 0.0, 0.0]), 0.0, 10.0).unwrap();
        assert!((t - 1.5).abs() < 1e-12 && (n - V3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let (t, n) = c.intersect(&ray([0.1, 0.0, 3.0], [0.0, 0.0, -1.0]), 0.0, 10.0).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && n == V3::new(0.0, 0.0, 1.0));
        assert!(c
            .intersect(&ray([-2.0, 0.0, 1.5], [1.0, 0.0, 0.0]), 0.0, 10.0)
            .is_none());
    }

    #[test]
    fn triangle_hit_and_miss() {
        let t = Primitive::triangle(V3::new(0.0, 0.0, 2.0), V3::new(1.0, 0.0, 2.0), V3::new(0.0, 1.0, 2.0));
        let (d, n) = t.intersect(&ray([0.2, 0.2, 0.0], [0.0, 0.0, 1.0]), 0.0, 10.0).unwrap();
        assert!((d - 2.0).abs() < 1e-12 && (n.z.abs() - 1.0).abs() < 1e-12);
        assert!(t.intersect(&ray([0.8, 0.8, 0.0], [0.0, 0.0, 1.0]), 0.0, 10.0).is_none());
        assert!(t.intersect(&ray([0.2, 0.2, 3.0], [0.0, 0.0, 1.0]), 0.0, 10.0).is_none());
    }

    #[test]
    fn sphere_hit() {
        let s = Primitive::sphere(V3::new(0.0, 0.0, 5.0), 1.0);
        let (t, n) = s.intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]), 0.0, 10.0).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && (n - V3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
