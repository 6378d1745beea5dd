//! Spatial tokens (SPEC section 4): a detected box in view p placed in
//! panoramic, agent-body coordinates.

use crate::detect::Detection;
use crate::geometry::FOV_DEG;

/// One spatial token.
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    /// THOR objectType.
    pub class: String,
    /// Panorama view 0..7.
    pub view: i8,
    /// Normalised box centre x in [0, 1].
    pub cx: f32,
    /// Normalised box centre y in [0, 1].
    pub cy: f32,
    /// Normalised box width.
    pub w: f32,
    /// Normalised box height.
    pub h: f32,
    /// Horizontal angle in the agent-body frame, degrees.
    pub theta_deg: f32,
    /// Vertical angle relative to the centre of the horizon range, degrees.
    pub phi_deg: f32,
    /// `[sin theta, cos theta, sin phi, w, h]`.
    pub vec: [f32; 5],
}

/// The token of a box in view `view` seen at camera horizon `horizon`.
/// A box with inclusive corners x1..x2 covers the span [x1, x2 + 1).
pub fn token(d: &Detection, view: u8, horizon: i32) -> Token {
    let (x1, y1, x2, y2) = (d.x1 as f64, d.y1 as f64, d.x2 as f64, d.y2 as f64);
    let cx = (x1 + x2 + 1.0) / 600.0;
    let cy = (y1 + y2 + 1.0) / 600.0;
    let w = (x2 - x1 + 1.0) / 300.0;
    let h = (y2 - y1 + 1.0) / 300.0;
    let t = (FOV_DEG / 2.0).to_radians().tan();
    let theta = (2.0 * (cx - 0.5) * t).atan().to_degrees() + 45.0 * view as f64;
    let delta = 15.0 - horizon as f64;
    let phi = (2.0 * (0.5 - cy) * t).atan().to_degrees() + delta;
    let (st, ct) = theta.to_radians().sin_cos();
    Token {
        class: d.class.clone(),
        view: view as i8,
        cx: cx as f32,
        cy: cy as f32,
        w: w as f32,
        h: h as f32,
        theta_deg: theta as f32,
        phi_deg: phi as f32,
        vec: [
            st as f32,
            ct as f32,
            phi.to_radians().sin() as f32,
            w as f32,
            h as f32,
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x1: i16, y1: i16, x2: i16, y2: i16) -> Detection {
        Detection {
            object_id: "Mug|+00.00|+00.00|+00.00".into(),
            class: "Mug".into(),
            x1,
            y1,
            x2,
            y2,
            pixels: 100,
            score: 1.0,
        }
    }

    #[test]
    fn centred_box_in_view_two_is_ninety_degrees_right() {
        // Pixels 140..159 span [140, 160): centre exactly 150 -> cx = 0.5.
        let t = token(&det(140, 140, 159, 159), 2, 15);
        assert_eq!(t.cx, 0.5);
        assert!((t.theta_deg - 90.0).abs() < 1e-5);
        assert!(t.phi_deg.abs() < 1e-5);
        assert!((t.vec[0] - 1.0).abs() < 1e-6 && t.vec[1].abs() < 1e-6);
        assert!((t.w - 20.0 / 300.0).abs() < 1e-7);
    }

    #[test]
    fn edges_of_the_view_are_thirty_degrees_off() {
        // A box covering the whole right half: cx = 0.75 -> atan(0.5 tan 30).
        let t = token(&det(150, 0, 299, 299), 0, 30);
        let expect = (0.5 * 30f64.to_radians().tan()).atan().to_degrees();
        assert!((t.theta_deg as f64 - expect).abs() < 1e-4);
        // Looking down 30: delta = -15, a centred box is 15 degrees below.
        assert!((t.phi_deg + 15.0).abs() < 1e-5);
        assert!((t.vec[2] as f64 - (-15f64).to_radians().sin()).abs() < 1e-6);
        // The whole image: theta = 0 at view 0, w = h = 1.
        let all = token(&det(0, 0, 299, 299), 0, 15);
        assert_eq!((all.cx, all.w, all.h), (0.5, 1.0, 1.0));
    }
}
