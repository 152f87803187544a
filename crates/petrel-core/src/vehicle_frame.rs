//! Petrel's world frame in an autopilot's local NED frame (the edge's MAVLink
//! link, `petrel-edge --vehicle`, and the vehicle stand-in's start).
//!
//! The world frame is right-handed with z up; `heading` is the compass
//! heading of its +x axis (0 = north, pi/2 = east, the default: x east,
//! y north, z up, ENU), and `origin_ned` is where the world's origin sits in
//! the autopilot's local frame. A 2D mission flies in the world's x-y plane
//! at `altitude` (m above the origin).
//!
//! world -> NED: n = o_n + x cos(psi) + y sin(psi),
//!               e = o_e + x sin(psi) - y cos(psi),
//!               d = o_d - z.

#[derive(Clone, Debug, PartialEq)]
pub struct VehicleFrame {
    pub origin_ned: [f64; 3],
    /// Compass heading of the world's +x axis (rad).
    pub heading: f64,
    /// A 2D mission's flight altitude above the origin (m).
    pub altitude: f64,
}

impl Default for VehicleFrame {
    fn default() -> Self {
        VehicleFrame {
            origin_ned: [0.0; 3],
            heading: std::f64::consts::FRAC_PI_2,
            altitude: 2.0,
        }
    }
}

impl VehicleFrame {
    /// A world vector (no origin) in NED.
    pub fn vector_to_ned(&self, w: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.heading.sin_cos();
        [w[0] * c + w[1] * s, w[0] * s - w[1] * c, -w[2]]
    }

    /// A NED vector in the world (the inverse rotation).
    pub fn vector_from_ned(&self, n: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.heading.sin_cos();
        [n[0] * c + n[1] * s, n[0] * s - n[1] * c, -n[2]]
    }

    /// A world point of `dim` (2 or 3) coordinates in NED; in 2D at the altitude.
    pub fn point_to_ned(&self, w: &[f64]) -> [f64; 3] {
        let z = if w.len() >= 3 { w[2] } else { self.altitude };
        let v = self.vector_to_ned([w[0], w[1], z]);
        [0, 1, 2].map(|i| self.origin_ned[i] + v[i])
    }

    /// A NED point in the world, its first `dim` coordinates.
    pub fn point_from_ned(&self, n: [f64; 3], dim: usize) -> Vec<f64> {
        let w = self.vector_from_ned([0, 1, 2].map(|i| n[i] - self.origin_ned[i]));
        w[..dim].to_vec()
    }

    /// The world height of a NED point (for a 2D mission's altitude hold).
    pub fn height_of(&self, n: [f64; 3]) -> f64 {
        self.origin_ned[2] - n[2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn the_default_frame_is_east_north_up() {
        let f = VehicleFrame::default();
        // World +x is east, +y north, +z up.
        assert!(close(&f.vector_to_ned([1.0, 0.0, 0.0]), &[0.0, 1.0, 0.0]));
        assert!(close(&f.vector_to_ned([0.0, 1.0, 0.0]), &[1.0, 0.0, 0.0]));
        assert!(close(&f.vector_to_ned([0.0, 0.0, 1.0]), &[0.0, 0.0, -1.0]));
    }

    #[test]
    fn a_heading_of_north_puts_y_to_the_west() {
        let f = VehicleFrame {
            heading: 0.0,
            ..VehicleFrame::default()
        };
        assert!(close(&f.vector_to_ned([1.0, 0.0, 0.0]), &[1.0, 0.0, 0.0]));
        assert!(close(&f.vector_to_ned([0.0, 1.0, 0.0]), &[0.0, -1.0, 0.0]));
    }

    #[test]
    fn the_world_frame_is_right_handed() {
        // x cross y = z, in NED coordinates too, for any heading.
        for h in [0.0, 0.3, 1.9, -2.5] {
            let f = VehicleFrame {
                heading: h,
                ..VehicleFrame::default()
            };
            let (x, y, z) = (
                f.vector_to_ned([1.0, 0.0, 0.0]),
                f.vector_to_ned([0.0, 1.0, 0.0]),
                f.vector_to_ned([0.0, 0.0, 1.0]),
            );
            let cross = [
                x[1] * y[2] - x[2] * y[1],
                x[2] * y[0] - x[0] * y[2],
                x[0] * y[1] - x[1] * y[0],
            ];
            assert!(close(&cross, &z), "heading {h}");
        }
    }

    #[test]
    fn points_round_trip_in_2d_and_3d() {
        let f = VehicleFrame {
            origin_ned: [12.0, -3.5, -1.0],
            heading: 0.7,
            altitude: 4.0,
        };
        for p in [vec![1.0, 2.0, 3.0], vec![-4.0, 0.5, 0.0]] {
            let n = f.point_to_ned(&p);
            assert!(close(&f.point_from_ned(n, 3), &p));
        }
        let p2 = [3.0, -1.0];
        let n = f.point_to_ned(&p2);
        assert!(close(&f.point_from_ned(n, 2), &p2));
        assert!((f.height_of(n) - 4.0).abs() < 1e-12);
        // The origin maps to the origin.
        assert!(close(&f.point_to_ned(&[0.0, 0.0, 0.0]), &f.origin_ned));
        for v in [[1.0, -2.0, 0.5], [0.0, 0.0, -1.0]] {
            assert!(close(&f.vector_from_ned(f.vector_to_ned(v)), &v));
        }
    }
}
