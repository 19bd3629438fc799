//! Poses and heading conventions (Habitat's).

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Position and heading of the agent's base. Heading is a rotation about +y, in radians; at 0
/// the agent looks along −z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: DVec3,
    pub heading_rad: f64,
}

impl Pose {
    pub fn new(position: DVec3, heading_rad: f64) -> Self {
        Self {
            position,
            heading_rad: wrap_angle_rad(heading_rad),
        }
    }

    /// Unit vector the agent looks along: (−sin h, 0, −cos h).
    pub fn forward(&self) -> DVec3 {
        forward_from_heading(self.heading_rad)
    }

    /// Quaternion `[x, y, z, w]` as R2R-CE stores `start_rotation`.
    pub fn rotation_xyzw(&self) -> [f64; 4] {
        quat_from_heading(self.heading_rad)
    }
}

/// (−sin h, 0, −cos h): the horizontal direction of heading `h`.
pub fn forward_from_heading(heading_rad: f64) -> DVec3 {
    DVec3::new(-heading_rad.sin(), 0.0, -heading_rad.cos())
}

/// Heading (radians, in (−π, π]) of a horizontal direction; inverse of [`forward_from_heading`].
pub fn heading_from_direction(dir: DVec3) -> f64 {
    (-dir.x).atan2(-dir.z)
}

/// Wrap an angle into (−π, π].
pub fn wrap_angle_rad(a: f64) -> f64 {
    let mut w = a.rem_euclid(TAU);
    if w > PI {
        w -= TAU;
    }
    w
}

/// Quaternion `[x, y, z, w]` of a rotation by `heading_rad` about +y.
pub fn quat_from_heading(heading_rad: f64) -> [f64; 4] {
    let q = DQuat::from_rotation_y(heading_rad);
    [q.x, q.y, q.z, q.w]
}

/// Heading of a quaternion `[x, y, z, w]`: the yaw of the rotated −z axis. Works for any unit
/// quaternion (R2R-CE stores pure yaw rotations, sometimes with w < 0).
pub fn heading_from_quat(q: [f64; 4]) -> f64 {
    let quat = DQuat::from_xyzw(q[0], q[1], q[2], q[3]).normalize();
    let f = quat * DVec3::NEG_Z;
    heading_from_direction(DVec3::new(f.x, 0.0, f.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_zero_looks_along_neg_z_and_left_is_ccw() {
        let p = Pose::new(DVec3::ZERO, 0.0);
        assert!((p.forward() - DVec3::NEG_Z).length() < 1e-12);
        // A left turn of 90° faces −x.
        let l = Pose::new(DVec3::ZERO, PI / 2.0);
        assert!((l.forward() - DVec3::NEG_X).length() < 1e-12);
    }

    #[test]
    fn quaternion_round_trip_matches_r2r_example() {
        // R2R-CE val_unseen episode 1: start_rotation [0, 0.6199, 0, -0.7847].
        let q = [0.0, 0.6198966754439885, 0.0, -0.7846834468583432];
        let h = heading_from_quat(q);
        // The same rotation built from h must rotate −z to the same direction.
        let back = quat_from_heading(h);
        let a = DQuat::from_xyzw(q[0], q[1], q[2], q[3]) * DVec3::NEG_Z;
        let b = DQuat::from_xyzw(back[0], back[1], back[2], back[3]) * DVec3::NEG_Z;
        assert!((a - b).length() < 1e-9, "{a} vs {b}");
        for deg in [-179.0f64, -90.0, 0.0, 15.0, 90.0, 180.0] {
            let h = deg.to_radians();
            let got = heading_from_quat(quat_from_heading(h));
            assert!(wrap_angle_rad(got - h).abs() < 1e-9);
        }
    }
}
